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

# The QEMU image (magtrack-fw-qemu.elf: the real application with simulated sensors) streaming to the
# host tools over a TCP socket: `magtrack-cli info`, `config` and `track` against it (firmware/scripts/
# qemu_track.py). Registered whenever the tools are built; skipped, saying so, without qemu-system-arm.
if(MAGTRACK_BUILD_TESTS AND MAGTRACK_BUILD_TOOLS)
  find_package(Python3 COMPONENTS Interpreter QUIET)
  if(NOT Python3_Interpreter_FOUND)
    message(STATUS "magtrack: firmware_qemu_track not registered: python3 not found (apt-get install python3)")
  else()
    if(MAGTRACK_QEMU_ARM)
      set(_magtrack_qemu "${MAGTRACK_QEMU_ARM}")
    else()
      set(_magtrack_qemu qemu-system-arm)
    endif()
    add_test(NAME firmware_qemu_track
      COMMAND "${Python3_EXECUTABLE}" "${PROJECT_SOURCE_DIR}/firmware/scripts/qemu_track.py"
              "${PROJECT_BINARY_DIR}/firmware/magtrack-fw-qemu.elf" "$<TARGET_FILE:magtrack-cli>" "${_magtrack_qemu}")
    set_tests_properties(firmware_qemu_track PROPERTIES LABELS "qemu;firmware" TIMEOUT 90 SKIP_RETURN_CODE 77)
  endif()
endif()
