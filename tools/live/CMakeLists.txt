# magtrack_live: the live view's HTTP server (cpp-httplib) and its page, over the library's
# PosePublisher; linked by magtrack-cli (`view`, `track --serve`) and its tests.
set(_page "${CMAKE_CURRENT_SOURCE_DIR}/view.html")
set(_page_cpp "${CMAKE_CURRENT_BINARY_DIR}/view_page.cpp")
add_custom_command(OUTPUT "${_page_cpp}"
  COMMAND ${CMAKE_COMMAND} -DIN=${_page} -DOUT=${_page_cpp} -P "${CMAKE_CURRENT_SOURCE_DIR}/embed_page.cmake"
  DEPENDS "${_page}" "${CMAKE_CURRENT_SOURCE_DIR}/embed_page.cmake"
  COMMENT "Embedding the live view's page")
add_library(magtrack_live STATIC live_server.cpp "${_page_cpp}")
target_include_directories(magtrack_live PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}")
target_link_libraries(magtrack_live PUBLIC magtrack::magtrack_static PRIVATE magtrack_warnings PkgConfig::HTTPLIB
  fmt::fmt nlohmann_json::nlohmann_json Threads::Threads)
