# Cross build of the STM32F405RG images (included from firmware/CMakeLists.txt when CMAKE_CROSSCOMPILING):
# magtrack-fw.elf for the board, magtrack-fw-qemu.elf for QEMU's netduinoplus2 (simulated sensors).
set(_board "${CMAKE_CURRENT_SOURCE_DIR}/board/stm32f405")
set(_qemu_board "${CMAKE_CURRENT_SOURCE_DIR}/board/qemu_netduinoplus2")

# The MCU part of the board layer, shared by both images: startup (vector table, reset handler),
# runtime, fault handlers, clocks, USART1 console, the main loop. An object library, so that the vector
# table and the handlers (referenced by nothing but the hardware) are always linked.
add_library(magtrack_fw_board_mcu OBJECT
  ${_board}/startup.cpp
  ${_board}/runtime.cpp
  ${_board}/faults.cpp
  ${_board}/bootloader.cpp
  ${_board}/system_clock.cpp
  ${_board}/systick_clock.cpp
  ${_board}/stm32_gpio_port.cpp
  ${_board}/usart_transport.cpp
  ${_board}/main_loop.cpp)
magtrack_fw_layer_view(magtrack_fw_board_mcu PUBLIC board)
target_link_libraries(magtrack_fw_board_mcu PUBLIC magtrack_fw_portable PRIVATE ${MAGTRACK_FW_WARNINGS})

# The rest of the real board: everything else that touches a register.
add_library(magtrack_fw_board OBJECT
  ${_board}/stm32_parallel_i2c.cpp
  ${_board}/adc.cpp
  ${_board}/otg_fs_device.cpp
  ${_board}/main.cpp)
magtrack_fw_layer_view(magtrack_fw_board PUBLIC board)
target_compile_definitions(magtrack_fw_board PRIVATE MAGTRACK_FW_VERSION="${PROJECT_VERSION}")
target_link_libraries(magtrack_fw_board PUBLIC magtrack_fw_portable PRIVATE ${MAGTRACK_FW_WARNINGS})

add_executable(magtrack-fw $<TARGET_OBJECTS:magtrack_fw_board_mcu> $<TARGET_OBJECTS:magtrack_fw_board>)
set_target_properties(magtrack-fw PROPERTIES SUFFIX ".elf")
target_link_libraries(magtrack-fw PRIVATE magtrack_fw_portable)
target_link_options(magtrack-fw PRIVATE
  "-T${_board}/stm32f405rg.ld" "-Wl,-Map=$<TARGET_FILE_DIR:magtrack-fw>/magtrack-fw.map" "-Wl,--print-memory-usage")
set_property(TARGET magtrack-fw APPEND PROPERTY LINK_DEPENDS "${_board}/stm32f405rg.ld")
target_compile_definitions(magtrack_fw_drivers PUBLIC MAGTRACK_FW_TARGET=1)

# The QEMU image: the same MCU layer and application; the sensors, EEPROM and control port simulated.
add_library(magtrack_fw_board_qemu OBJECT ${_qemu_board}/main.cpp ${_qemu_board}/timer_clock.cpp)
magtrack_fw_layer_view(magtrack_fw_board_qemu PUBLIC board)
target_link_libraries(magtrack_fw_board_qemu PUBLIC magtrack_fw_portable magtrack_fw_sim_models PRIVATE ${MAGTRACK_FW_WARNINGS})
add_executable(magtrack-fw-qemu $<TARGET_OBJECTS:magtrack_fw_board_mcu> $<TARGET_OBJECTS:magtrack_fw_board_qemu>)
set_target_properties(magtrack-fw-qemu PROPERTIES SUFFIX ".elf")
target_link_libraries(magtrack-fw-qemu PRIVATE magtrack_fw_sim_models magtrack_fw_portable)
target_link_options(magtrack-fw-qemu PRIVATE
  "-T${_board}/stm32f405rg.ld" "-Wl,-Map=$<TARGET_FILE_DIR:magtrack-fw-qemu>/magtrack-fw-qemu.map")
set_property(TARGET magtrack-fw-qemu APPEND PROPERTY LINK_DEPENDS "${_board}/stm32f405rg.ld")

if(NOT CMAKE_OBJCOPY)
  find_program(CMAKE_OBJCOPY arm-none-eabi-objcopy REQUIRED)
endif()
if(NOT CMAKE_SIZE)
  find_program(CMAKE_SIZE arm-none-eabi-size REQUIRED)
endif()

add_custom_command(TARGET magtrack-fw POST_BUILD
  COMMAND "${CMAKE_OBJCOPY}" -O binary "$<TARGET_FILE:magtrack-fw>" "$<TARGET_FILE_DIR:magtrack-fw>/magtrack-fw.bin"
  COMMAND "${CMAKE_OBJCOPY}" -O ihex "$<TARGET_FILE:magtrack-fw>" "$<TARGET_FILE_DIR:magtrack-fw>/magtrack-fw.hex"
  COMMAND "${CMAKE_SIZE}" "$<TARGET_FILE:magtrack-fw>"
  COMMAND "${CMAKE_COMMAND}" -DELF=$<TARGET_FILE:magtrack-fw> -DNAME=magtrack-fw -DSIZE=${CMAKE_SIZE}
          -DFLASH_BYTES=1048576 -DRAM_BYTES=131072 -DFLASH_BUDGET=65536 -DRAM_BUDGET=32768
          -P "${_board}/print_usage.cmake"
  BYPRODUCTS "${CMAKE_CURRENT_BINARY_DIR}/magtrack-fw.bin" "${CMAKE_CURRENT_BINARY_DIR}/magtrack-fw.hex"
  COMMENT "magtrack-fw: .bin, .hex and memory use"
  VERBATIM)

# The QEMU image's memory use: the same report; its RAM holds the 96 KB EEPROM model besides what the
# board's image needs, so only the real image has the 32 KB budget (this one must fit the 128 KB).
add_custom_command(TARGET magtrack-fw-qemu POST_BUILD
  COMMAND "${CMAKE_COMMAND}" -DELF=$<TARGET_FILE:magtrack-fw-qemu> -DNAME=magtrack-fw-qemu -DSIZE=${CMAKE_SIZE}
          -DFLASH_BYTES=1048576 -DRAM_BYTES=131072 -DFLASH_BUDGET=65536 -DRAM_BUDGET=131072
          -P "${_board}/print_usage.cmake"
  COMMENT "magtrack-fw-qemu: memory use"
  VERBATIM)

# `ctest` in the cross build dir boots the image on QEMU (netduinoplus2 = STM32F405) when available.
find_program(MAGTRACK_QEMU_ARM qemu-system-arm)
if(MAGTRACK_QEMU_ARM)
  enable_testing()
  add_test(NAME firmware_qemu_smoke
    COMMAND sh "${CMAKE_CURRENT_SOURCE_DIR}/scripts/qemu-smoke.sh" "$<TARGET_FILE:magtrack-fw>" "${MAGTRACK_QEMU_ARM}")
  set_tests_properties(firmware_qemu_smoke PROPERTIES LABELS "firmware;qemu" TIMEOUT 30)
endif()
# The QEMU image answering every command while it streams (firmware/scripts/qemu_image_test.py; the
# host build also tracks it with magtrack-cli). Skipped, saying so, without qemu-system-arm.
find_package(Python3 COMPONENTS Interpreter QUIET)
if(Python3_Interpreter_FOUND)
  enable_testing()
  if(MAGTRACK_QEMU_ARM)
    set(_qemu "${MAGTRACK_QEMU_ARM}")
  else()
    set(_qemu qemu-system-arm)
  endif()
  add_test(NAME firmware_qemu_commands_while_streaming
    COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/scripts/qemu_image_test.py" commands
            "$<TARGET_FILE:magtrack-fw-qemu>" "${_qemu}")
  set_tests_properties(firmware_qemu_commands_while_streaming PROPERTIES
    LABELS "firmware;qemu" TIMEOUT 90 SKIP_RETURN_CODE 77)
endif()
