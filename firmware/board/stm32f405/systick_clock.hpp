// hw::Clock on the target: SysTick interrupt every millisecond, busy waits by calibrated loops.
#pragma once

#include <cstdint>

#include "hw/clock.hpp"

namespace magtrack::fw::stm32 {

class SysTickClock final : public hw::Clock {
 public:
  // Starts SysTick at 1 kHz from the core clock.
  explicit SysTickClock(std::uint32_t core_hz);
  std::uint32_t now_ms() override;
  void delay_us(std::uint32_t us) override;

 private:
  std::uint32_t loops_per_us_;
};

// Half an SCL period as a calibrated spin loop.
class SpinDelay final : public hw::BitDelay {
 public:
  SpinDelay(std::uint32_t core_hz, std::uint32_t ns);
  void wait() override;

 private:
  std::uint32_t loops_;
};

}  // namespace magtrack::fw::stm32
