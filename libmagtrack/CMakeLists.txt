# libmagtrack: two libraries, each built once as objects and linked shared and static.
#   magtrack::core          core/: the maths (base, wire, model, fit, track, calibration, sim; Eigen, Ceres,
#                           fmt and nlohmann_json inside). An app that only fits links this: no libusb.
#   magtrack::magtrack      io/: core plus the I/O (transport, recording, device, pipeline: libusb, tty,
#                           TCP, process, sim transports, recordings, the device client, Session, rows).
#   magtrack::core_static, magtrack::magtrack_static   the same as static libraries.
# Hidden visibility and a version script (exports.map): the shared libraries export the MAGTRACK_EXPORT
# declarations of the public headers only (magtrack/export.hpp); tests/check_exports.cmake checks it.
configure_file(core/include/magtrack/version.hpp.in "${PROJECT_BINARY_DIR}/generated/magtrack/version.hpp" @ONLY)

# Folders are targets, and the folders in them subsystems: a source belongs to the target and the
# subsystem whose folder holds it (docs/architecture.md maps them). Each target's public headers are in
# its include/magtrack/; its internal headers sit beside their sources and are included by subsystem
# ("base/json_parse.hpp"). Core is compiled seeing core's headers only: an I/O header, or an internal
# header of the I/O library, is not found there (tests/layers/ holds the probes that must fail).
set(MAGTRACK_CORE_SUBSYSTEMS base wire model fit track calibration sim)
set(MAGTRACK_IO_SUBSYSTEMS transport recording device pipeline)

# target_dir: core | io; the sources of its subsystems, and a check that no folder is left out.
function(magtrack_target_sources out target_dir)
  set(sources "")
  foreach(sub ${ARGN})
    file(GLOB s CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/${target_dir}/${sub}/*.cpp")
    if(NOT s)
      message(FATAL_ERROR "libmagtrack/${target_dir}/${sub}/ holds no source (libmagtrack/CMakeLists.txt)")
    endif()
    list(APPEND sources ${s})
  endforeach()
  file(GLOB entries LIST_DIRECTORIES true RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}/${target_dir}"
    "${CMAKE_CURRENT_SOURCE_DIR}/${target_dir}/*")
  foreach(e ${entries})
    if(NOT e STREQUAL "include" AND NOT e IN_LIST ARGN)
      message(FATAL_ERROR "libmagtrack/${target_dir}/${e} is not a subsystem of the ${target_dir} library: "
                          "add it to MAGTRACK_${target_dir}_SUBSYSTEMS (libmagtrack/CMakeLists.txt) or move it")
    endif()
  endforeach()
  set(${out} ${sources} PARENT_SCOPE)
endfunction()
magtrack_target_sources(MAGTRACK_CORE_SOURCES core ${MAGTRACK_CORE_SUBSYSTEMS})
magtrack_target_sources(MAGTRACK_IO_SOURCES io ${MAGTRACK_IO_SUBSYSTEMS})
set(MAGTRACK_CORE_INCLUDE "${CMAKE_CURRENT_SOURCE_DIR}/core/include")
set(MAGTRACK_IO_INCLUDE "${CMAKE_CURRENT_SOURCE_DIR}/io/include")
set(MAGTRACK_CORE_INCLUDE "${MAGTRACK_CORE_INCLUDE}" PARENT_SCOPE)
set(MAGTRACK_IO_INCLUDE "${MAGTRACK_IO_INCLUDE}" PARENT_SCOPE)

# name: core | magtrack; dir: its folder; the objects, then a shared and a static library of them.
function(magtrack_library name dir sources)
  cmake_parse_arguments(_l "" "" "PUBLIC_LIBS;PRIVATE_LIBS;SHARED_DEPS;STATIC_DEPS" ${ARGN})
  add_library(magtrack_${name}_objects OBJECT ${sources})
  target_include_directories(magtrack_${name}_objects
    PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/${dir}/include" "${PROJECT_BINARY_DIR}/generated"
    PRIVATE "${CMAKE_CURRENT_SOURCE_DIR}/${dir}")
  target_link_libraries(magtrack_${name}_objects PUBLIC Eigen3::Eigen PRIVATE magtrack_warnings ${_l_PRIVATE_LIBS})
  # What a source of this library sees beyond the objects' usage requirements, for the layer probes
  # (tests/CMakeLists.txt) to compile exactly as one.
  set_target_properties(magtrack_${name}_objects PROPERTIES
    MAGTRACK_PRIVATE_INCLUDE "${CMAKE_CURRENT_SOURCE_DIR}/${dir}" MAGTRACK_PRIVATE_LIBS "${_l_PRIVATE_LIBS}")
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
      "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/${dir}/include>"
      "$<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/generated>"
      "$<INSTALL_INTERFACE:include>")
    target_compile_features(${t} PUBLIC cxx_std_20)
    target_link_libraries(${t} PUBLIC Eigen3::Eigen ${_l_PUBLIC_LIBS} PRIVATE ${_l_PRIVATE_LIBS})
    set_target_properties(${t} PROPERTIES OUTPUT_NAME ${out})
    if(kind STREQUAL "shared")
      target_link_options(${t} PRIVATE "LINKER:--version-script=${CMAKE_CURRENT_SOURCE_DIR}/exports.map")
      set_property(TARGET ${t} APPEND PROPERTY LINK_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/exports.map")
    endif()
  endforeach()
endfunction()

magtrack_library(core core "${MAGTRACK_CORE_SOURCES}"
  PRIVATE_LIBS Ceres::ceres fmt::fmt nlohmann_json::nlohmann_json)
magtrack_library(magtrack io "${MAGTRACK_IO_SOURCES}"
  PRIVATE_LIBS fmt::fmt nlohmann_json::nlohmann_json PkgConfig::LIBUSB Threads::Threads)
# The I/O library stands on core: it sees core's public headers (not its internal ones), and links
# shared on shared, static on static.
target_include_directories(magtrack_magtrack_objects PUBLIC "${MAGTRACK_CORE_INCLUDE}")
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
