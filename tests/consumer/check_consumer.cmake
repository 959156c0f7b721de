# ctest driver: install magtrack into a scratch prefix, build tests/consumer against it
# (CMake package and pkg-config), run the results. Any failure is fatal.
function(run)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  message(STATUS "$ ${ARGN}\n${out}${err}")
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "command failed (${rc}): ${ARGN}")
  endif()
endfunction()

set(prefix "${WORK_DIR}/prefix")
file(REMOVE_RECURSE "${WORK_DIR}")
run(${CMAKE_COMMAND} --install "${MAGTRACK_BINARY_DIR}" --prefix "${prefix}")

foreach(f include/magtrack/wire.hpp include/magtrack/version.hpp lib/cmake/magtrack/magtrackConfig.cmake
          lib/pkgconfig/magtrack.pc lib/pkgconfig/magtrack-core.pc lib/libmagtrack.a lib/libmagtrack_core.a include/magtrack/magtrack.hpp lib/udev/rules.d/70-magtrack.rules)
  if(NOT EXISTS "${prefix}/${f}")
    message(FATAL_ERROR "not installed: ${f}")
  endif()
endforeach()
if(WITH_TOOLS)
  # The tools, and the simulated device beside them: the installed magtrack-cli must find and run the
  # installed magtrack-fw-sim for `sim:` (nothing from the build tree on the way: MAGTRACK_FW_SIM unset,
  # PATH without the build tree).
  foreach(f bin/magtrack-cli bin/magtrack-calibrate bin/magtrack-fw-sim)
    if(NOT EXISTS "${prefix}/${f}")
      message(FATAL_ERROR "not installed: ${f}")
    endif()
  endforeach()
  unset(ENV{MAGTRACK_FW_SIM})
  set(saved_path "$ENV{PATH}")
  set(ENV{PATH} "/usr/bin:/bin")
  execute_process(COMMAND "${prefix}/bin/magtrack-cli" info -d "sim:--sensors 0x0F"
                  RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  message(STATUS "$ magtrack-cli info -d sim (installed)\n${out}${err}")
  if(NOT rc EQUAL 0 OR NOT out MATCHES "K = 4, map 0x0F")
    message(FATAL_ERROR "the installed magtrack-cli could not run the installed magtrack-fw-sim (${rc})")
  endif()
  set(ENV{PATH} "${saved_path}")
endif()
file(GLOB shared "${prefix}/lib/libmagtrack.so*")
if(NOT shared)
  message(FATAL_ERROR "shared library not installed")
endif()

run(${CMAKE_COMMAND} -S "${CONSUMER_SOURCE_DIR}" -B "${WORK_DIR}/build" -G "${CMAKE_GENERATOR}"
    -DCMAKE_CXX_COMPILER=${CXX} -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_BUILD_TYPE=Release
    -DFIT_EXAMPLE=${EXAMPLES_SOURCE_DIR}/fit_frame.cpp)
run(${CMAKE_COMMAND} --build "${WORK_DIR}/build")
run("${WORK_DIR}/build/consumer_shared")
run("${WORK_DIR}/build/consumer_static")
# An app that only fits links magtrack::core: it runs, and it does not even load libusb.
run("${WORK_DIR}/build/consumer_core")
run("${WORK_DIR}/build/consumer_core_static")
execute_process(COMMAND readelf -d "${WORK_DIR}/build/consumer_core" OUTPUT_VARIABLE dyn)
if(dyn MATCHES "libusb" OR dyn MATCHES "libmagtrack\\.so")
  message(FATAL_ERROR "consumer_core (magtrack::core) needs libusb or libmagtrack.so:\n${dyn}")
endif()

# The examples against the installed package; the Session example runs from the source root as the
# README says (it reads examples/paper-3x5.json).
run(${CMAKE_COMMAND} -S "${EXAMPLES_SOURCE_DIR}" -B "${WORK_DIR}/examples" -G "${CMAKE_GENERATOR}"
    -DCMAKE_CXX_COMPILER=${CXX} -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_BUILD_TYPE=Release)
run(${CMAKE_COMMAND} --build "${WORK_DIR}/examples")
execute_process(COMMAND "${WORK_DIR}/examples/track_simulated" WORKING_DIRECTORY "${SOURCE_ROOT}" RESULT_VARIABLE rc
                OUTPUT_VARIABLE out ERROR_VARIABLE err)
message(STATUS "$ track_simulated (installed package, from the source root)\n${out}${err}")
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "the README's example failed against the installed package (${rc})")
endif()
run("${WORK_DIR}/examples/fit_frame")

# pkg-config route: compile and link the same program by hand.
set(ENV{PKG_CONFIG_PATH} "${prefix}/lib/pkgconfig")
execute_process(COMMAND pkg-config --cflags --libs magtrack RESULT_VARIABLE rc OUTPUT_VARIABLE flags
                OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "pkg-config --cflags --libs magtrack failed")
endif()
separate_arguments(flags UNIX_COMMAND "${flags}")
run(${CXX} -std=c++20 "${CONSUMER_SOURCE_DIR}/main.cpp" ${flags} -Wl,-rpath,${prefix}/lib -o "${WORK_DIR}/consumer_pc")
run("${WORK_DIR}/consumer_pc")

# magtrack-core alone by pkg-config (the fit example).
execute_process(COMMAND pkg-config --cflags --libs magtrack-core RESULT_VARIABLE rc OUTPUT_VARIABLE flags
                OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "pkg-config --cflags --libs magtrack-core failed")
endif()
separate_arguments(flags UNIX_COMMAND "${flags}")
run(${CXX} -std=c++20 "${EXAMPLES_SOURCE_DIR}/fit_frame.cpp" ${flags} -Wl,-rpath,${prefix}/lib -o "${WORK_DIR}/fit_pc")
run("${WORK_DIR}/fit_pc")

# pkg-config --static: the static libraries with everything they need, the Session example (I/O and
# core), run from the source root.
execute_process(COMMAND pkg-config --static --cflags --libs magtrack RESULT_VARIABLE rc OUTPUT_VARIABLE flags
                OUTPUT_STRIP_TRAILING_WHITESPACE)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "pkg-config --static --cflags --libs magtrack failed")
endif()
separate_arguments(flags UNIX_COMMAND "${flags}")
list(TRANSFORM flags REPLACE "^-lmagtrack$" "${prefix}/lib/libmagtrack.a")
list(TRANSFORM flags REPLACE "^-lmagtrack_core$" "${prefix}/lib/libmagtrack_core.a")
run(${CXX} -std=c++20 "${EXAMPLES_SOURCE_DIR}/track_simulated.cpp" ${flags} -o "${WORK_DIR}/track_static_pc")
execute_process(COMMAND "${WORK_DIR}/track_static_pc" WORKING_DIRECTORY "${SOURCE_ROOT}" RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "the example linked with pkg-config --static failed (${rc})")
endif()
