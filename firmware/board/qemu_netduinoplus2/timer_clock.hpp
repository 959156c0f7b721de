// hw::Clock of the QEMU image: TIM2 counting microseconds, free running, read on every call.
//
// Why not SysTick, as on the board: QEMU raises SysTick from a host timer, and when its vCPU thread is
// not scheduled for longer than a millisecond (a loaded host), several ticks fall due at once and the
// NVIC's single pending bit keeps one of them. A millisecond counter kept by the interrupt then falls
// behind the wall clock (measured: 0.75x on a loaded 2-core host, SysTick loaded for QEMU's 168 MHz).
// QEMU computes a timer's CNT from its virtual clock at the read, so a counter read loses nothing.
#pragma once

#include <cstdint>

#include "hw/clock.hpp"

namespace magtrack::fw::qemu {

class TimerClock final : public hw::Clock {
 public:
  // QEMU's STM32F405 timers count their input at a fixed 1 GHz of virtual time (not APB1's clock).
  static constexpr std::uint32_t kTimerInputHz = 1'000'000'000;

  TimerClock();  // starts TIM2 at 1 MHz, counting up through all 32 bits
  std::uint32_t now_ms() override { return static_cast<std::uint32_t>(advance() / 1000u); }
  // The low 32 bits of the microsecond count: consistent with now_ms() * 1000 (both wrap modulo 2^32).
  std::uint32_t now_us() override { return static_cast<std::uint32_t>(advance()); }
  void delay_us(std::uint32_t us) override;

 private:
  // Adds the counter's progress since the last call (thread mode only): microseconds since start.
  std::uint64_t advance();
  std::uint64_t total_us_ = 0;
  std::uint32_t last_count_ = 0;
};

}  // namespace magtrack::fw::qemu
