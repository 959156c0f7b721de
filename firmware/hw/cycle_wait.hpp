// Busy waits on a free-running 32-bit cycle counter (the Cortex-M4 DWT CYCCNT on the target, a fake
// counter in host tests). The arithmetic lives here, portable, so it is tested on the host; the board
// only supplies the counter (board/stm32f405/systick_clock.hpp).
//
// A Counter is any type with `std::uint32_t read()` returning the cycle count, wrapping modulo 2^32.
#pragma once

#include <cstdint>

namespace magtrack::fw::hw {

// Cycles of a `core_hz` clock in `ns` nanoseconds, rounded up: a wait may be longer, never shorter.
constexpr std::uint32_t cycles_for_ns(std::uint32_t core_hz, std::uint32_t ns) {
  return static_cast<std::uint32_t>((static_cast<std::uint64_t>(core_hz) * ns + 999'999'999u) / 1'000'000'000u);
}

// Cycles per microsecond, rounded up (168 at 168 MHz, 16 on the 16 MHz HSI).
constexpr std::uint32_t cycles_per_us(std::uint32_t core_hz) { return (core_hz + 999'999u) / 1'000'000u; }

// Whether `cycles` have passed from `start` to `now`. Differences of the wrapping counter, so it is
// right across the 2^32 wrap as long as less than 2^32 cycles (25 s at 168 MHz) have passed.
constexpr bool cycles_elapsed(std::uint32_t start, std::uint32_t now, std::uint32_t cycles) {
  return static_cast<std::uint32_t>(now - start) >= cycles;
}

// Longest single wait: half the counter range, so a wait can never be mistaken for a wrapped one.
inline constexpr std::uint32_t kMaxWaitCycles = 0x8000'0000u;

// Waits until `cycles` (<= kMaxWaitCycles) have passed since the call.
template <class Counter>
[[gnu::always_inline]] inline void wait_cycles(Counter& counter, std::uint32_t cycles) {
  const std::uint32_t start = counter.read();
  while (!cycles_elapsed(start, counter.read(), cycles)) {
  }
}

// Waits at least `us` microseconds, in pieces short enough for the 32-bit counter (any `us`).
template <class Counter>
void wait_us(Counter& counter, std::uint32_t core_hz, std::uint32_t us) {
  const std::uint32_t per_us = cycles_per_us(core_hz);
  const std::uint32_t max_us = kMaxWaitCycles / per_us;  // ~12.7 s at 168 MHz
  while (us > 0) {
    const std::uint32_t piece = us < max_us ? us : max_us;
    wait_cycles(counter, piece * per_us);
    us -= piece;
  }
}

}  // namespace magtrack::fw::hw
