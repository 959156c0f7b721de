// Core clock bring-up: 168 MHz from the PLL (HSE 8 MHz crystal, or HSI 16 MHz if the crystal does not
// start), with bounded waits, so the firmware also boots where RCC is not emulated (QEMU).
#pragma once

#include <cstdint>

namespace magtrack::fw::stm32 {

enum class ClockSource : std::uint8_t { kHsi16 = 0, kPllFromHse = 1, kPllFromHsi = 2 };

struct SystemClock {
  ClockSource source;
  std::uint32_t core_hz;  // HCLK
  std::uint32_t apb1_hz;
  std::uint32_t apb2_hz;
};

SystemClock init_system_clock();

}  // namespace magtrack::fw::stm32
