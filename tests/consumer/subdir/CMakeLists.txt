# A downstream project that vendors magtrack with add_subdirectory(): it gets magtrack::magtrack
# and none of magtrack's tests, tools, firmware or install rules.
cmake_minimum_required(VERSION 3.22)
project(magtrack_subdir_consumer LANGUAGES CXX)
add_subdirectory("${MAGTRACK_SOURCE_DIR}" magtrack)
if(TARGET magtrack-cli OR TARGET unit_tests)
  message(FATAL_ERROR "add_subdirectory(magtrack) must not build its tools or tests")
endif()
add_executable(consumer_subdir ../main.cpp)
target_link_libraries(consumer_subdir PRIVATE magtrack::magtrack)
