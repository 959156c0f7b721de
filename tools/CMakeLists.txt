# The command-line tools: thin layers of argument parsing and printing over libmagtrack.
add_subdirectory(live)  # magtrack_live: the live view's server (magtrack-cli view, track --serve)
# magtrack_svg_plot: the SVG drawing both tools share (plot, plan --format svg, the calibration report).
add_library(magtrack_svg_plot STATIC common/svg_plot.cpp)
target_include_directories(magtrack_svg_plot PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/common")
target_link_libraries(magtrack_svg_plot PRIVATE magtrack_warnings fmt::fmt)
foreach(tool magtrack-cli magtrack-calibrate)
  file(GLOB srcs CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/${tool}/*.cpp")
  if(srcs)
    add_executable(${tool} ${srcs})
    target_include_directories(${tool} PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/common")
    target_link_libraries(${tool} PRIVATE magtrack::magtrack_static magtrack_warnings CLI11::CLI11 fmt::fmt
      nlohmann_json::nlohmann_json magtrack_svg_plot)
    if(tool STREQUAL "magtrack-cli")
      target_link_libraries(${tool} PRIVATE magtrack_live)
    endif()
    if(MAGTRACK_INSTALL)
      install(TARGETS ${tool} RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
    endif()
  endif()
endforeach()

# magtrack-fw-sim (the firmware on the simulated board, firmware/CMakeLists.txt) is what `sim:` runs;
# installed beside the tools, where the installed magtrack-cli looks first (docs/devices.md).
if(MAGTRACK_INSTALL AND TARGET magtrack-fw-sim)
  install(TARGETS magtrack-fw-sim RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()
