// Entry into the STM32F405's ROM bootloader (system memory, AN2606: USB DFU on PA11/PA12 with the HSE,
// also USART1/3), for a firmware update over USB (`dfu` console command, then dfu-util on the host).
//
// The ROM bootloader expects the MCU as a reset leaves it (clocks on the HSI, no peripheral set up), so
// the request is a word in .noinit RAM and a system reset; the reset handler looks at the word before
// anything else and, when it is set, clears it and jumps into system memory instead of booting.
#pragma once

namespace magtrack::fw::stm32 {

// Records the request and resets (on battery the reset releases the battery hold: the board switches
// off, so a firmware update needs USB power, as DFU does anyway).
[[noreturn]] void enter_system_bootloader();
// Called first by Reset_Handler: jumps into the ROM bootloader when enter_system_bootloader() asked,
// else returns at once. The request is cleared first, so the next reset boots the firmware again.
void jump_to_bootloader_if_requested();

}  // namespace magtrack::fw::stm32
