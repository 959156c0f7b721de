// hw::Clock for host tests: time moves only when the test (or a delay) moves it.
#pragma once

#include <cstdint>

#include "hw/clock.hpp"

namespace magtrack::fw::sim {

class FakeClock final : public hw::Clock {
 public:
  explicit FakeClock(std::uint32_t start_ms = 0) : ms_(start_ms) {}
  std::uint32_t now_ms() override { return ms_; }
  std::uint32_t now_us() override { return ms_ * 1000u + us_; }
  void delay_us(std::uint32_t us) override {
    us_ += us;
    ms_ += us_ / 1000;
    us_ %= 1000;
  }
  void advance_ms(std::uint32_t ms) { ms_ += ms; }  // wraps modulo 2^32 like SysTick's counter
  void set_ms(std::uint32_t ms) { ms_ = ms; }

 private:
  std::uint32_t ms_;
  std::uint32_t us_ = 0;
};

}  // namespace magtrack::fw::sim
