// Time: a free-running millisecond counter (SysTick on the target) and short busy waits.
#pragma once

#include <cstdint>

namespace magtrack::fw::hw {

class Clock {
 public:
  virtual ~Clock() = default;

  // Milliseconds since boot; wraps around modulo 2^32 (after ~49.7 days). Compare with differences.
  virtual std::uint32_t now_ms() = 0;

  // Busy-waits at least `us` microseconds.
  virtual void delay_us(std::uint32_t us) = 0;

  void delay_ms(std::uint32_t ms) {
    for (std::uint32_t i = 0; i < ms; ++i) delay_us(1000);
  }

 protected:
  Clock() = default;
  Clock(const Clock&) = default;
  Clock& operator=(const Clock&) = default;
};

// The I2C engine's quarter-bit wait (a few hundred nanoseconds): a separate, tiny interface so the
// target can spin a calibrated loop and the host can make it free.
class BitDelay {
 public:
  virtual ~BitDelay() = default;
  virtual void wait() = 0;

 protected:
  BitDelay() = default;
  BitDelay(const BitDelay&) = default;
  BitDelay& operator=(const BitDelay&) = default;
};

}  // namespace magtrack::fw::hw
