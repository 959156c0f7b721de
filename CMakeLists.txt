# magtrack: host library, tools, tests and (as a cross sub-build) the STM32 firmware, in one tree.
cmake_minimum_required(VERSION 3.22)

# The version, in one place: the VERSION file (the firmware's CMakeLists.txt reads it too).
file(STRINGS "${CMAKE_CURRENT_SOURCE_DIR}/VERSION" MAGTRACK_VERSION LIMIT_COUNT 1)
project(magtrack
  VERSION ${MAGTRACK_VERSION}
  DESCRIPTION "Real-time magnetic dipole tracking with an array of 3-axis magnetometers"
  HOMEPAGE_URL "https://example.invalid/magtrack"
  LANGUAGES C CXX)

# Install, export and test only when this is the top-level project (fmt's rule), so that
# add_subdirectory(magtrack) in a user's tree just gives the library targets.
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  set(MAGTRACK_TOP_LEVEL ON)
else()
  set(MAGTRACK_TOP_LEVEL OFF)
endif()

option(MAGTRACK_BUILD_TESTS "Build the tests (GoogleTest, ctest)" ${MAGTRACK_TOP_LEVEL})
option(MAGTRACK_BUILD_BENCHMARKS "Build the benchmarks (Google Benchmark)" ${MAGTRACK_TOP_LEVEL})
option(MAGTRACK_BUILD_TOOLS "Build magtrack-cli and magtrack-calibrate" ${MAGTRACK_TOP_LEVEL})
option(MAGTRACK_BUILD_FIRMWARE "Cross-build the STM32 firmware image (needs gcc-arm-none-eabi)" ${MAGTRACK_TOP_LEVEL})
option(MAGTRACK_INSTALL "Generate install and export rules" ${MAGTRACK_TOP_LEVEL})
option(MAGTRACK_WERROR "Treat compiler warnings as errors" OFF)
option(MAGTRACK_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(MAGTRACK_FUZZ "Build libFuzzer targets (needs clang)" OFF)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES AND MAGTRACK_TOP_LEVEL)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")

# The 'firmware' preset configures this tree with cmake/arm-none-eabi.cmake: then only the image is built.
if(CMAKE_CROSSCOMPILING)
  add_subdirectory(firmware)
  return()
endif()
include(GNUInstallDirs)
include(MagtrackCompiler)
include(MagtrackDependencies)

# The Python module: ON when an interpreter with numpy, its headers and pybind11 are found (never with the
# sanitizers: a plain python3 cannot load an ASan-instrumented module).
# (Looked for only at the top level or when asked for: a parent project's tree gets no Python probe.)
if(MAGTRACK_TOP_LEVEL OR MAGTRACK_BUILD_PYTHON)
  include(MagtrackPython)
endif()
if(MAGTRACK_TOP_LEVEL AND MAGTRACK_PYTHON_DEPS_FOUND AND NOT MAGTRACK_SANITIZE)
  set(_magtrack_python_default ON)
else()
  set(_magtrack_python_default OFF)
endif()
option(MAGTRACK_BUILD_PYTHON "Build the Python module magtrack (pybind11, numpy)" ${_magtrack_python_default})
if(MAGTRACK_TOP_LEVEL AND NOT MAGTRACK_BUILD_PYTHON AND NOT MAGTRACK_PYTHON_DEPS_FOUND)
  message(STATUS "magtrack: the Python module is off (apt-get install ${MAGTRACK_PYTHON_MISSING}, or "
                 "scripts/setup-deps.sh; then configure with -DMAGTRACK_BUILD_PYTHON=ON)")
endif()
if(MAGTRACK_BUILD_PYTHON AND NOT MAGTRACK_PYTHON_DEPS_FOUND)
  message(FATAL_ERROR "magtrack: MAGTRACK_BUILD_PYTHON is ON but its dependencies are missing. Install the Debian "
                      "packages: apt-get install ${MAGTRACK_PYTHON_MISSING} (or run scripts/setup-deps.sh)")
endif()

add_subdirectory(libmagtrack)

# Portable firmware modules are also compiled for the host, so their tests run under ctest.
add_subdirectory(firmware firmware-host)

if(MAGTRACK_BUILD_TOOLS)
  add_subdirectory(tools)
endif()

if(MAGTRACK_BUILD_TESTS)
  enable_testing()
  add_subdirectory(examples)  # built and run by ctest (tests/CMakeLists.txt)
  add_subdirectory(tests)
endif()

if(MAGTRACK_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()

if(MAGTRACK_BUILD_PYTHON)
  add_subdirectory(python)
endif()

if(MAGTRACK_FUZZ)
  enable_testing()
  add_subdirectory(tests/fuzz)
endif()

if(MAGTRACK_BUILD_FIRMWARE)
  include(MagtrackFirmware)
endif()

if(MAGTRACK_INSTALL)
  include(MagtrackInstall)
endif()
