# Cross-builds firmware/ for the STM32 target as a sub-build of the host tree, so one
# `cmake --build` produces magtrack-fw.elf/.bin/.hex (in <build>/firmware) and prints flash and RAM use.
include(ExternalProject)

find_program(MAGTRACK_ARM_GCC arm-none-eabi-gcc)
if(NOT MAGTRACK_ARM_GCC)
  message(FATAL_ERROR "magtrack: the firmware needs the ARM cross compiler, which was not found. Install the "
                      "Debian packages: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi "
                      "libstdc++-arm-none-eabi-newlib  (or configure with -DMAGTRACK_BUILD_FIRMWARE=OFF)")
endif()

ExternalProject_Add(magtrack_firmware
  SOURCE_DIR "${PROJECT_SOURCE_DIR}/firmware"
  BINARY_DIR "${PROJECT_BINARY_DIR}/firmware"
  CMAKE_ARGS
    -DCMAKE_TOOLCHAIN_FILE=${PROJECT_SOURCE_DIR}/cmake/arm-none-eabi.cmake
    -DCMAKE_BUILD_TYPE=MinSizeRel
    -DMAGTRACK_WERROR=${MAGTRACK_WERROR}
  CMAKE_GENERATOR "${CMAKE_GENERATOR}"
  BUILD_ALWAYS ON
  INSTALL_COMMAND ""
  USES_TERMINAL_BUILD ON)

# ctest boots the image built above on QEMU's netduinoplus2 (an STM32F405) when qemu-system-arm is
# installed: boot, SysTick-driven scheduler and console on the real binary (firmware/scripts/qemu-smoke.sh).
find_program(MAGTRACK_QEMU_ARM qemu-system-arm)
if(MAGTRACK_BUILD_TESTS AND MAGTRACK_QEMU_ARM)
  add_test(NAME firmware_qemu_smoke
    COMMAND sh "${PROJECT_SOURCE_DIR}/firmware/scripts/qemu-smoke.sh"
            "${PROJECT_BINARY_DIR}/firmware/magtrack-fw.elf" "${MAGTRACK_QEMU_ARM}")
  set_tests_properties(firmware_qemu_smoke PROPERTIES LABELS "firmware;qemu" TIMEOUT 30)
endif()

# The QEMU image (magtrack-fw-qemu.elf: the real application with simulated sensors) on a TCP serial port
# (firmware/scripts/qemu_image_test.py): tracked by `magtrack-cli info`, `config` and `track`
# (firmware_qemu_track, needs the tools), and answering every command sent while frames stream
# (firmware_qemu_commands_while_streaming). Registered without qemu-system-arm too: then skipped, saying so.
find_package(Python3 COMPONENTS Interpreter QUIET)
if(MAGTRACK_BUILD_TESTS AND NOT Python3_Interpreter_FOUND)
  message(STATUS "magtrack: the QEMU image's tests are not registered: python3 not found (apt-get install python3)")
elseif(MAGTRACK_BUILD_TESTS)
  if(MAGTRACK_QEMU_ARM)
    set(_magtrack_qemu "${MAGTRACK_QEMU_ARM}")
  else()
    set(_magtrack_qemu qemu-system-arm)
  endif()
  set(_magtrack_qemu_test "${PROJECT_SOURCE_DIR}/firmware/scripts/qemu_image_test.py")
  set(_magtrack_qemu_elf "${PROJECT_BINARY_DIR}/firmware/magtrack-fw-qemu.elf")
  add_test(NAME firmware_qemu_commands_while_streaming
    COMMAND "${Python3_EXECUTABLE}" "${_magtrack_qemu_test}" commands "${_magtrack_qemu_elf}" "${_magtrack_qemu}")
  set_tests_properties(firmware_qemu_commands_while_streaming PROPERTIES
    LABELS "qemu;firmware" TIMEOUT 90 SKIP_RETURN_CODE 77)
  if(MAGTRACK_BUILD_TOOLS)
    add_test(NAME firmware_qemu_track
      COMMAND "${Python3_EXECUTABLE}" "${_magtrack_qemu_test}" track "${_magtrack_qemu_elf}" "$<TARGET_FILE:magtrack-cli>"
              "${_magtrack_qemu}")
    set_tests_properties(firmware_qemu_track PROPERTIES LABELS "qemu;firmware" TIMEOUT 90 SKIP_RETURN_CODE 77)
  endif()
endif()
