# libmagtrack: one set of objects, linked as a shared and a static library.
#   magtrack::magtrack         shared (what most users want)
#   magtrack::magtrack_static  static
configure_file(include/magtrack/version.hpp.in "${PROJECT_BINARY_DIR}/generated/magtrack/version.hpp" @ONLY)

file(GLOB MAGTRACK_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp")

add_library(magtrack_objects OBJECT ${MAGTRACK_SOURCES})
target_include_directories(magtrack_objects
  PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/include" "${PROJECT_BINARY_DIR}/generated"
  PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/src")
target_link_libraries(magtrack_objects
  PUBLIC Eigen3::Eigen
  PRIVATE magtrack_warnings Ceres::ceres fmt::fmt nlohmann_json::nlohmann_json PkgConfig::LIBUSB Threads::Threads)
set_target_properties(magtrack_objects PROPERTIES POSITION_INDEPENDENT_CODE ON)
# `#pragma omp simd` marks the fit's per-sensor reductions as vectorisable (no OpenMP runtime).
# -fno-math-errno: sqrt inlines (and vectorises) without the errno fallback call; nothing reads errno.
target_compile_options(magtrack_objects PRIVATE -fopenmp-simd -fno-math-errno)

foreach(kind shared static)
  string(TOUPPER ${kind} KIND)
  add_library(magtrack_${kind} ${KIND} $<TARGET_OBJECTS:magtrack_objects>)
  add_library(magtrack::magtrack_${kind} ALIAS magtrack_${kind})
  target_include_directories(magtrack_${kind} PUBLIC
    "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>"
    "$<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/generated>"
    "$<INSTALL_INTERFACE:include>")
  target_compile_features(magtrack_${kind} PUBLIC cxx_std_20)
  target_link_libraries(magtrack_${kind}
    PUBLIC Eigen3::Eigen Threads::Threads
    PRIVATE Ceres::ceres fmt::fmt nlohmann_json::nlohmann_json PkgConfig::LIBUSB)
  set_target_properties(magtrack_${kind} PROPERTIES OUTPUT_NAME magtrack EXPORT_NAME magtrack_${kind})
endforeach()
set_target_properties(magtrack_shared PROPERTIES
  EXPORT_NAME magtrack VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})
add_library(magtrack::magtrack ALIAS magtrack_shared)
