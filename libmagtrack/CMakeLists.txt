# libmagtrack: two libraries, each built once as objects and linked shared and static.
#   magtrack::core          the maths: wire codec and decoder, geometry, dipole model and fits, tracker,
#                           calibration and its files, precision, the synthetic sensor model (Eigen, Ceres,
#                           fmt and nlohmann_json inside). An app that only fits links this: no libusb.
#   magtrack::magtrack      core plus the I/O: transports (libusb, tty, TCP, process, sim), recordings,
#                           the device client, sources, Session, pose rows.
#   magtrack::core_static, magtrack::magtrack_static   the same as static libraries.
# Hidden visibility: the shared libraries export the MAGTRACK_EXPORT declarations of the public headers
# only (magtrack/export.hpp); tests/check_exports.cmake checks it.
configure_file(include/magtrack/version.hpp.in "${PROJECT_BINARY_DIR}/generated/magtrack/version.hpp" @ONLY)

set(_src "${CMAKE_CURRENT_SOURCE_DIR}/src")
set(MAGTRACK_CORE_SOURCES
  calibration.cpp calibration_file.cpp calibration_precision.cpp calibration_solve.cpp calibration_temperature.cpp
  dipole_fit.cpp dipole_fit_lm.cpp dipole_fit_single.cpp dipole_fit_varpro.cpp dipole_model.cpp files.cpp frame_decoder.cpp
  geometry.cpp grid_projection.cpp json_parse.cpp magnet_model.cpp motion_filter.cpp multi_tracker.cpp precision.cpp
  sim.cpp sim_cylinder.cpp sim_device.cpp sim_scene.cpp tracker.cpp version.cpp)
set(MAGTRACK_IO_SOURCES
  device_client.cpp dfu.cpp dfu_usb.cpp fd_transports.cpp file_transport.cpp pose_output.cpp pose_publisher.cpp
  recording_reader.cpp recording_replay.cpp
  recording_writer.cpp session.cpp source.cpp transports.cpp usb_transport.cpp)
list(TRANSFORM MAGTRACK_CORE_SOURCES PREPEND "${_src}/")
list(TRANSFORM MAGTRACK_IO_SOURCES PREPEND "${_src}/")
# Every source file belongs to one of the two lists.
file(GLOB _all CONFIGURE_DEPENDS "${_src}/*.cpp")
foreach(f ${_all})
  if(NOT f IN_LIST MAGTRACK_CORE_SOURCES AND NOT f IN_LIST MAGTRACK_IO_SOURCES)
    message(FATAL_ERROR "${f} is in neither MAGTRACK_CORE_SOURCES nor MAGTRACK_IO_SOURCES (libmagtrack/CMakeLists.txt)")
  endif()
endforeach()

# name: core | magtrack; the objects, then a shared and a static library of them.
function(magtrack_library name sources)
  cmake_parse_arguments(_l "" "" "PUBLIC_LIBS;PRIVATE_LIBS;SHARED_DEPS;STATIC_DEPS" ${ARGN})
  add_library(magtrack_${name}_objects OBJECT ${sources})
  target_include_directories(magtrack_${name}_objects
    PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/include" "${PROJECT_BINARY_DIR}/generated"
    PRIVATE "${_src}")
  target_link_libraries(magtrack_${name}_objects PUBLIC Eigen3::Eigen PRIVATE magtrack_warnings ${_l_PRIVATE_LIBS})
  target_compile_features(magtrack_${name}_objects PUBLIC cxx_std_20)
  set_target_properties(magtrack_${name}_objects PROPERTIES POSITION_INDEPENDENT_CODE ON
    CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
  # `#pragma omp simd` marks the fit's per-sensor reductions as vectorisable (no OpenMP runtime).
  # -fno-math-errno: sqrt inlines (and vectorises) without the errno fallback call; nothing reads errno.
  target_compile_options(magtrack_${name}_objects PRIVATE -fopenmp-simd -fno-math-errno)

  set(base magtrack_${name})
  set(out ${name})
  if(name STREQUAL "magtrack")
    set(base magtrack)
  else()
    set(out magtrack_${name})
  endif()
  foreach(kind shared static)
    string(TOUPPER ${kind} KIND)
    set(t ${base}_${kind})
    add_library(${t} ${KIND} $<TARGET_OBJECTS:magtrack_${name}_objects>)
    target_include_directories(${t} PUBLIC
      "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>"
      "$<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/generated>"
      "$<INSTALL_INTERFACE:include>")
    target_compile_features(${t} PUBLIC cxx_std_20)
    target_link_libraries(${t} PUBLIC Eigen3::Eigen ${_l_PUBLIC_LIBS} PRIVATE ${_l_PRIVATE_LIBS})
    set_target_properties(${t} PROPERTIES OUTPUT_NAME ${out})
  endforeach()
endfunction()

magtrack_library(core "${MAGTRACK_CORE_SOURCES}"
  PRIVATE_LIBS Ceres::ceres fmt::fmt nlohmann_json::nlohmann_json)
magtrack_library(magtrack "${MAGTRACK_IO_SOURCES}"
  PRIVATE_LIBS fmt::fmt nlohmann_json::nlohmann_json PkgConfig::LIBUSB Threads::Threads)
# The I/O library stands on core: shared on shared, static on static.
target_link_libraries(magtrack_shared PUBLIC magtrack_core_shared)
target_link_libraries(magtrack_static PUBLIC magtrack_core_static)

set_target_properties(magtrack_core_shared PROPERTIES EXPORT_NAME core VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR})
set_target_properties(magtrack_core_static PROPERTIES EXPORT_NAME core_static)
# $ORIGIN: the installed libmagtrack.so finds libmagtrack_core.so beside it (an app's RUNPATH does not
# reach the dependencies of its libraries).
set_target_properties(magtrack_shared PROPERTIES EXPORT_NAME magtrack VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR}.${PROJECT_VERSION_MINOR} INSTALL_RPATH "$ORIGIN")
set_target_properties(magtrack_static PROPERTIES EXPORT_NAME magtrack_static)
add_library(magtrack::core ALIAS magtrack_core_shared)
add_library(magtrack::core_static ALIAS magtrack_core_static)
add_library(magtrack::magtrack ALIAS magtrack_shared)
add_library(magtrack::magtrack_static ALIAS magtrack_static)
