# A tiny downstream project: proves the installed package is found and links, shared and static.
cmake_minimum_required(VERSION 3.22)
project(magtrack_consumer LANGUAGES CXX)
find_package(magtrack 0.1 CONFIG REQUIRED)
add_executable(consumer_shared main.cpp)
target_link_libraries(consumer_shared PRIVATE magtrack::magtrack)
add_executable(consumer_static main.cpp)
target_link_libraries(consumer_static PRIVATE magtrack::magtrack_static)
# The maths alone: an app that only fits (examples/fit_frame.cpp), shared and static.
add_executable(consumer_core "${FIT_EXAMPLE}")
target_link_libraries(consumer_core PRIVATE magtrack::core)
add_executable(consumer_core_static "${FIT_EXAMPLE}")
target_link_libraries(consumer_core_static PRIVATE magtrack::core_static)
