# Finds every host dependency. A missing one stops configuration naming the Debian 12 package that
# provides it (scripts/setup-deps.sh installs them all).

# magtrack_require(<find_package args...> DEBIAN <package>)
macro(magtrack_require name)
  cmake_parse_arguments(_mr "" "DEBIAN" "" ${ARGN})
  find_package(${name} ${_mr_UNPARSED_ARGUMENTS} QUIET)
  if(NOT ${name}_FOUND)
    message(FATAL_ERROR
      "magtrack: dependency '${name}' not found. Install the Debian package: apt-get install ${_mr_DEBIAN}\n"
      "(or run scripts/setup-deps.sh, which installs everything the project needs)")
  endif()
endmacro()

find_package(Threads REQUIRED)
magtrack_require(Eigen3 3.3 NO_MODULE DEBIAN libeigen3-dev)
magtrack_require(Ceres 2.0 DEBIAN libceres-dev)
magtrack_require(fmt DEBIAN libfmt-dev)
magtrack_require(nlohmann_json 3.2 DEBIAN nlohmann-json3-dev)

find_package(PkgConfig QUIET)
if(NOT PKG_CONFIG_FOUND)
  message(FATAL_ERROR "magtrack: pkg-config not found. Install the Debian package: apt-get install pkg-config")
endif()
pkg_check_modules(LIBUSB QUIET IMPORTED_TARGET libusb-1.0>=1.0.20)
if(NOT LIBUSB_FOUND)
  message(FATAL_ERROR "magtrack: libusb-1.0 not found. Install the Debian package: apt-get install libusb-1.0-0-dev")
endif()

if(MAGTRACK_BUILD_TOOLS)
  magtrack_require(CLI11 DEBIAN libcli11-dev)
  # The live view's HTTP server (magtrack-cli view, track --serve). Debian builds cpp-httplib as a shared
  # library; its pkg-config file gives the definitions the library was built with (they change its ABI).
  pkg_check_modules(HTTPLIB QUIET IMPORTED_TARGET cpp-httplib>=0.11)
  if(NOT HTTPLIB_FOUND)
    message(FATAL_ERROR "magtrack: cpp-httplib not found (magtrack-cli's live view). Install the Debian package: "
                        "apt-get install libcpp-httplib-dev (or run scripts/setup-deps.sh)")
  endif()
endif()
if(MAGTRACK_BUILD_TESTS)
  magtrack_require(GTest DEBIAN "libgtest-dev libgmock-dev")
  if(NOT TARGET GTest::gmock)
    message(FATAL_ERROR "magtrack: GoogleMock not found. Install the Debian package: apt-get install libgmock-dev")
  endif()
endif()
if(MAGTRACK_BUILD_BENCHMARKS)
  magtrack_require(benchmark DEBIAN libbenchmark-dev)
endif()
