# magtrack firmware.
#   * Cross build (cmake/arm-none-eabi.cmake): the STM32F405RG image magtrack-fw.elf/.bin/.hex.
#   * Host build (add_subdirectory from the top level, or this folder on its own with the host compiler):
#     the portable layers (magtrack_fw_hw, _util, _drivers, _app; magtrack_fw_portable = all of them),
#     the device models (magtrack_fw_sim_models, sim/models), the simulated board and its programs
#     (magtrack_fw_sim, sim/host) and the GoogleTest tests.
# Works both as a top-level project and as a subdirectory of the magtrack tree.
cmake_minimum_required(VERSION 3.22)
file(STRINGS "${CMAKE_CURRENT_LIST_DIR}/../VERSION" MAGTRACK_FW_VERSION_STRING LIMIT_COUNT 1)  # the one version
project(magtrack_firmware VERSION ${MAGTRACK_FW_VERSION_STRING} LANGUAGES C CXX)

if(NOT DEFINED CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 20)
  set(CMAKE_CXX_STANDARD_REQUIRED ON)
  set(CMAKE_CXX_EXTENSIONS OFF)
endif()
option(MAGTRACK_WERROR "Treat compiler warnings as errors" OFF)

# The wire codec is shared with the host library (one header, never copied).
get_filename_component(MAGTRACK_FW_WIRE_INCLUDE "${CMAKE_CURRENT_SOURCE_DIR}/../libmagtrack/core/include" ABSOLUTE)
if(NOT EXISTS "${MAGTRACK_FW_WIRE_INCLUDE}/magtrack/wire.hpp")
  message(FATAL_ERROR "magtrack firmware: ${MAGTRACK_FW_WIRE_INCLUDE}/magtrack/wire.hpp not found")
endif()

# Warning flags: the project's magtrack_warnings when the tree provides it, else our own copy of that set.
if(TARGET magtrack_warnings)
  set(MAGTRACK_FW_WARNINGS magtrack_warnings)
else()
  add_library(magtrack_fw_warnings INTERFACE)
  target_compile_options(magtrack_fw_warnings INTERFACE
    -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wsign-conversion
    $<$<COMPILE_LANGUAGE:CXX>:-Wnon-virtual-dtor -Wold-style-cast -Woverloaded-virtual>
    -Wnull-dereference -Wdouble-promotion -Wformat=2
    $<$<BOOL:${MAGTRACK_WERROR}>:-Werror>)
  set(MAGTRACK_FW_WARNINGS magtrack_fw_warnings)
endif()

# ---- Layers. Each one's headers are seen through a folder that holds only that layer (a symbolic
# link to it), so a target sees its own layer and the layers it links, and no others: app/ cannot
# include board/ or any driver, drivers/ cannot include app/, hw/ includes nothing of the firmware.
#   hw (interfaces)  <-  util  <-  drivers (implement hw's interfaces: I2C engine, sensor parts, EEPROM, USB)
#                        util  <-  app (uses hw's interfaces only, so it names no part)
#   app + drivers  <-  board (target) / sim (host): they build the drivers and hand them to app
#   sim/models (heap-free, also in the QEMU image)  <-  sim/host (host only)
set(MAGTRACK_FW_LAYERS "${CMAKE_CURRENT_BINARY_DIR}/layers")
function(magtrack_fw_layer_view target scope layer)  # layer: a folder of this one, e.g. "app" or "sim/host"
  string(REPLACE "/" "_" view_name "${layer}")
  set(view "${MAGTRACK_FW_LAYERS}/${view_name}")
  if(NOT EXISTS "${view}/${layer}")
    get_filename_component(link_parent "${view}/${layer}" DIRECTORY)
    file(MAKE_DIRECTORY "${link_parent}")
    file(CREATE_LINK "${CMAKE_CURRENT_SOURCE_DIR}/${layer}" "${view}/${layer}" SYMBOLIC)
  endif()
  target_include_directories(${target} ${scope} "${view}")
endfunction()

add_library(magtrack_fw_hw INTERFACE)
magtrack_fw_layer_view(magtrack_fw_hw INTERFACE hw)
target_compile_features(magtrack_fw_hw INTERFACE cxx_std_20)

add_library(magtrack_fw_util INTERFACE)
magtrack_fw_layer_view(magtrack_fw_util INTERFACE util)
target_link_libraries(magtrack_fw_util INTERFACE magtrack_fw_hw)

# No registers, no heap, no exceptions; compiled for the target and for the host.
add_library(magtrack_fw_drivers STATIC
  drivers/parallel_i2c.cpp
  drivers/ist8308.cpp
  drivers/eeprom_24m01.cpp
  drivers/usb_device_core.cpp
  drivers/usb_cdc_acm.cpp)
magtrack_fw_layer_view(magtrack_fw_drivers PUBLIC drivers)
target_link_libraries(magtrack_fw_drivers PUBLIC magtrack_fw_hw magtrack_fw_util PRIVATE ${MAGTRACK_FW_WARNINGS})

add_library(magtrack_fw_app STATIC
  app/scheduler.cpp
  app/sampler.cpp
  app/command_parser.cpp
  app/console.cpp
  app/ascii_format.cpp
  app/buttons.cpp
  app/cal_recorder.cpp
  app/fault_record.cpp
  app/power_task.cpp
  app/application.cpp)
magtrack_fw_layer_view(magtrack_fw_app PUBLIC app)
target_include_directories(magtrack_fw_app PUBLIC "${MAGTRACK_FW_WIRE_INCLUDE}")
target_compile_definitions(magtrack_fw_app PRIVATE MAGTRACK_FW_VERSION="${PROJECT_VERSION}")
# Not the drivers: the board hands app its hardware as hw interfaces (the sensors as hw::MagnetometerArray).
target_link_libraries(magtrack_fw_app PUBLIC magtrack_fw_util magtrack_fw_hw PRIVATE ${MAGTRACK_FW_WARNINGS})

# Everything portable (what the board and the simulated board build on).
add_library(magtrack_fw_portable INTERFACE)
target_link_libraries(magtrack_fw_portable INTERFACE magtrack_fw_app magtrack_fw_drivers magtrack_fw_util magtrack_fw_hw)

# sim/models: the simulated hardware that needs no heap and no OS (open-drain port, bit-level I2C slave,
# IST8308 model, the paper's circle scene, the memory EEPROM, the control port, the fake clock): compiled
# for the host's simulated board and its tests, and for the QEMU image, where it stands in for what QEMU
# does not emulate.
add_library(magtrack_fw_sim_models STATIC
  sim/models/sim_gpio_port.cpp
  sim/models/sim_i2c_device.cpp
  sim/models/sim_register_device.cpp
  sim/models/sim_ist8308.cpp
  sim/models/paper_circle_scene.cpp)
magtrack_fw_layer_view(magtrack_fw_sim_models PUBLIC sim/models)
target_link_libraries(magtrack_fw_sim_models PUBLIC magtrack_fw_portable PRIVATE ${MAGTRACK_FW_WARNINGS})

if(CMAKE_CROSSCOMPILING)
  include(board/stm32f405/board.cmake)
  return()
endif()

# ---- host: simulated board and tests -------------------------------------------------------------
# sim/host: what only the host runs (heap, OS): the 24M01 model, the 8-sensor board, HostBoard, the
# links (TCP, pty, faults), the USB host port, and the programs' sources.
add_library(magtrack_fw_sim STATIC
  sim/host/sim_eeprom.cpp
  sim/host/host_board.cpp
  sim/host/tcp_listener.cpp
  sim/host/link_faults.cpp
  sim/host/pty_listener.cpp
  sim/host/usb_host_port.cpp)
magtrack_fw_layer_view(magtrack_fw_sim PUBLIC sim/host)
target_link_libraries(magtrack_fw_sim PUBLIC magtrack_fw_sim_models magtrack_fw_portable PRIVATE ${MAGTRACK_FW_WARNINGS})

if(NOT DEFINED MAGTRACK_BUILD_TESTS)
  set(MAGTRACK_BUILD_TESTS ON)
endif()
if(MAGTRACK_BUILD_TESTS)
  if(NOT TARGET GTest::gtest_main)
    find_package(GTest REQUIRED)
  endif()
  enable_testing()
  include(GoogleTest)
  # The layers' boundaries: probes compiled with one layer's usage requirements only. The allowed
  # one is part of the build; the forbidden ones are built by the tests and must fail.
  add_library(firmware_layer_probe_ok OBJECT tests/layers/app_sees_its_layers.cpp)
  target_link_libraries(firmware_layer_probe_ok PRIVATE magtrack_fw_app)
  foreach(probe app_includes_board:magtrack_fw_app app_includes_sim:magtrack_fw_app app_includes_ist8308:magtrack_fw_app
                drivers_includes_app:magtrack_fw_drivers drivers_includes_board:magtrack_fw_drivers
                util_includes_drivers:magtrack_fw_util hw_includes_util:magtrack_fw_hw
                sim_models_includes_host:magtrack_fw_sim_models)
    string(REPLACE ":" ";" probe "${probe}")
    list(GET probe 0 file)
    list(GET probe 1 layer)
    add_library(firmware_layer_probe_${file} OBJECT EXCLUDE_FROM_ALL tests/layers/${file}.cpp)
    target_link_libraries(firmware_layer_probe_${file} PRIVATE ${layer})
    add_test(NAME firmware_layer_${file}_is_refused
      COMMAND "${CMAKE_COMMAND}" --build "${CMAKE_BINARY_DIR}" --target firmware_layer_probe_${file})
    # Refused for the right reason (the header is not found), not for any failure; serial, since it
    # runs the build tool in the build tree.
    set_tests_properties(firmware_layer_${file}_is_refused PROPERTIES
      PASS_REGULAR_EXPRESSION "(No such file or directory|file not found)" RUN_SERIAL TRUE LABELS firmware)
  endforeach()
  # One executable for every firmware test file (firmware_tests); ctest lists each test by its name.
  file(GLOB _fw_tests CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/tests/*_test.cpp")
  add_executable(firmware_tests ${_fw_tests})
  magtrack_fw_layer_view(firmware_tests PRIVATE tests)
  target_link_libraries(firmware_tests PRIVATE magtrack_fw_sim ${MAGTRACK_FW_WARNINGS} GTest::gmock GTest::gtest_main)
  if(TARGET magtrack_test_debug_info)
    target_link_libraries(firmware_tests PRIVATE magtrack_test_debug_info)
  endif()
  gtest_discover_tests(firmware_tests PROPERTIES LABELS firmware DISCOVERY_TIMEOUT 60)
  # Inside the magtrack tree, the QEMU image's scene is also compared with the library's.
  if(TARGET magtrack::core_static)
    target_link_libraries(firmware_tests PRIVATE magtrack::core_static)
    set_source_files_properties(tests/paper_circle_scene_test.cpp PROPERTIES COMPILE_DEFINITIONS MAGTRACK_FW_TEST_WITH_LIBRARY=1)
  endif()
endif()

# magtrack-fw-sim: the application on the simulated board as a program (stdin/stdout or TCP, real time or
# faster). Its command line is CLI11, like the tools' (which make CLI11 required in a full build); without
# it only the program is left out.
if(NOT TARGET CLI11::CLI11)
  find_package(CLI11 CONFIG QUIET)
endif()
if(NOT TARGET CLI11::CLI11)
  message(STATUS "magtrack firmware: magtrack-fw-sim not built: CLI11 not found (apt-get install libcli11-dev)")
  return()
endif()
add_executable(magtrack-fw-sim sim/host/host_board_main.cpp)
target_link_libraries(magtrack-fw-sim PRIVATE magtrack_fw_sim CLI11::CLI11 ${MAGTRACK_FW_WARNINGS})
if(TARGET magtrack::magtrack_static)
  # Inside the magtrack tree the sensors can be fed from the library's synthetic sensor model.
  target_sources(magtrack-fw-sim PRIVATE sim/host/library_feed.cpp)
  target_compile_definitions(magtrack-fw-sim PRIVATE MAGTRACK_FW_SIM_WITH_LIBRARY=1)
  target_link_libraries(magtrack-fw-sim PRIVATE magtrack::magtrack_static)
endif()

# magtrack-usb-sim: simulated boards on a umockdev-emulated USB bus (usbdevfs), so libmagtrack's libusb
# transport runs against the firmware's real USB class in tests (tests/integration/usb_umockdev_test.cpp).
# Needs umockdev (apt-get install umockdev libumockdev-dev) and the library's sensor model.
find_package(PkgConfig QUIET)
if(PkgConfig_FOUND)
  pkg_check_modules(UMOCKDEV QUIET IMPORTED_TARGET umockdev-1.0)
endif()
if(UMOCKDEV_FOUND AND TARGET magtrack::magtrack_static)
  add_executable(magtrack-usb-sim sim/host/usb_sim_main.cpp sim/host/library_feed.cpp)
  target_link_libraries(magtrack-usb-sim PRIVATE magtrack_fw_sim magtrack::magtrack_static CLI11::CLI11
    PkgConfig::UMOCKDEV ${MAGTRACK_FW_WARNINGS})
  set(MAGTRACK_USB_SIM_BUILT ON CACHE INTERNAL "magtrack-usb-sim is part of the build")
else()
  message(STATUS "magtrack firmware: magtrack-usb-sim not built: umockdev not found (apt-get install umockdev libumockdev-dev); the USB tests will be skipped")
  set(MAGTRACK_USB_SIM_BUILT OFF CACHE INTERNAL "magtrack-usb-sim is part of the build")
endif()
