# Cross build of the STM32F405RG image (included from firmware/CMakeLists.txt when CMAKE_CROSSCOMPILING).
set(_board "${CMAKE_CURRENT_SOURCE_DIR}/board/stm32f405")

# The board layer: everything that touches a register. An object library, so that the vector table
# and the handlers (referenced by nothing but the hardware) are always linked.
add_library(magtrack_fw_board OBJECT
  ${_board}/startup.cpp
  ${_board}/runtime.cpp
  ${_board}/faults.cpp
  ${_board}/system_clock.cpp
  ${_board}/systick_clock.cpp
  ${_board}/stm32_gpio_port.cpp
  ${_board}/stm32_parallel_i2c.cpp
  ${_board}/usart_transport.cpp
  ${_board}/adc.cpp
  ${_board}/otg_fs_device.cpp
  ${_board}/main.cpp)
magtrack_fw_layer_view(magtrack_fw_board PUBLIC board)
target_compile_definitions(magtrack_fw_board PRIVATE MAGTRACK_FW_VERSION="${PROJECT_VERSION}")
target_link_libraries(magtrack_fw_board PUBLIC magtrack_fw_portable PRIVATE ${MAGTRACK_FW_WARNINGS})

add_executable(magtrack-fw $<TARGET_OBJECTS:magtrack_fw_board>)
set_target_properties(magtrack-fw PROPERTIES SUFFIX ".elf")
target_link_libraries(magtrack-fw PRIVATE magtrack_fw_portable)
target_link_options(magtrack-fw PRIVATE
  "-T${_board}/stm32f405rg.ld" "-Wl,-Map=$<TARGET_FILE_DIR:magtrack-fw>/magtrack-fw.map" "-Wl,--print-memory-usage")
set_property(TARGET magtrack-fw APPEND PROPERTY LINK_DEPENDS "${_board}/stm32f405rg.ld")
target_compile_definitions(magtrack_fw_drivers PUBLIC MAGTRACK_FW_TARGET=1)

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
  COMMAND "${CMAKE_COMMAND}" -DELF=$<TARGET_FILE:magtrack-fw> -DSIZE=${CMAKE_SIZE}
          -DFLASH_BYTES=1048576 -DRAM_BYTES=131072 -DFLASH_BUDGET=65536 -DRAM_BUDGET=32768
          -P "${_board}/print_usage.cmake"
  BYPRODUCTS "${CMAKE_CURRENT_BINARY_DIR}/magtrack-fw.bin" "${CMAKE_CURRENT_BINARY_DIR}/magtrack-fw.hex"
  COMMENT "magtrack-fw: .bin, .hex and memory use"
  VERBATIM)

# `ctest` in the cross build dir boots the image on QEMU (netduinoplus2 = STM32F405) when available.
find_program(MAGTRACK_QEMU_ARM qemu-system-arm)
if(MAGTRACK_QEMU_ARM)
  enable_testing()
  add_test(NAME firmware_qemu_smoke
    COMMAND sh "${CMAKE_CURRENT_SOURCE_DIR}/scripts/qemu-smoke.sh" "$<TARGET_FILE:magtrack-fw>" "${MAGTRACK_QEMU_ARM}")
  set_tests_properties(firmware_qemu_smoke PROPERTIES LABELS "firmware;qemu" TIMEOUT 30)
endif()
