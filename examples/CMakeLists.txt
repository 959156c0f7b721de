# Small complete programs that use libmagtrack, built and run by ctest (label 'examples'). They build in
# this tree (add_subdirectory from the top level) or on their own against an installed package:
#   cmake -S examples -B build/examples -DCMAKE_PREFIX_PATH=/usr/local && cmake --build build/examples
cmake_minimum_required(VERSION 3.22)
project(magtrack_examples LANGUAGES CXX)
if(NOT TARGET magtrack::magtrack)
  find_package(magtrack CONFIG REQUIRED)
endif()

foreach(example track_simulated track_source calibrate fit_frame)
  add_executable(example_${example} ${example}.cpp)
  set_target_properties(example_${example} PROPERTIES OUTPUT_NAME ${example})
  target_compile_features(example_${example} PRIVATE cxx_std_20)
  target_link_libraries(example_${example} PRIVATE magtrack::magtrack)
  if(TARGET magtrack_test_debug_info)  # in the magtrack tree: line tables only (cmake/MagtrackCompiler.cmake)
    target_link_libraries(example_${example} PRIVATE magtrack_test_debug_info)
  endif()
endforeach()
