// Time: a free-running millisecond counter (SysTick on the target) and short busy waits.
#pragma once

#include <cstdint>

namespace magtrack::fw::hw {

class Clock {
 public:
  virtual ~Clock() = default;

  // Milliseconds since boot; wraps around modulo 2^32 (after ~49.7 days). Compare with differences.
  virtual std::uint32_t now_ms() = 0;

  // Microseconds since boot, wrapping modulo 2^32 (every ~71.6 minutes): for measuring short
  // durations with differences. Backends without a finer counter derive it from now_ms().
  virtual std::uint32_t now_us() { return now_ms() * 1000u; }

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

// The I2C engine's bit waits (about a microsecond): a separate, tiny interface so the target can wait
// on its cycle counter and the host can make them free (or count them, for the timing model).
// Each wait lasts at least its time from the call, so the code around it only lengthens a phase.
class BitDelay {
 public:
  virtual ~BitDelay() = default;
  // SCL low, bus free between STOP and START (fast mode: t_LOW, t_BUF >= 1.3 us).
  virtual void wait_low() = 0;
  // SCL high, START/STOP setup and hold (fast mode: t_HIGH, t_SU;STA, t_HD;STA, t_SU;STO >= 0.6 us).
  virtual void wait_high() = 0;

 protected:
  BitDelay() = default;
  BitDelay(const BitDelay&) = default;
  BitDelay& operator=(const BitDelay&) = default;
};

}  // namespace magtrack::fw::hw
