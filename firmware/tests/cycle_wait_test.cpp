// The cycle-counter waits (hw/cycle_wait.hpp) against a fake counter: rounding, the 2^32 wrap, and
// waits longer than the counter's range.
#include "hw/cycle_wait.hpp"

#include <gtest/gtest.h>

#include <cstdint>

namespace magtrack::fw {
namespace {

// Advances by `step` cycles per read (a wait loop iteration), wrapping like CYCCNT; counts the total.
struct FakeCounter {
  std::uint32_t value = 0;
  std::uint32_t step = 1;
  std::uint64_t total = 0;  // cycles passed since the test began, unwrapped
  std::uint32_t read() {
    const std::uint32_t v = value;
    value += step;
    total += step;
    return v;
  }
};

TEST(CycleWait, CyclesForADelayRoundUp) {
  // 168 MHz: 1.3 us is 218.4 cycles -> 219; 0.6 us is 100.8 -> 101; exact values stay exact.
  EXPECT_EQ(hw::cycles_for_ns(168'000'000, 1300), 219u);
  EXPECT_EQ(hw::cycles_for_ns(168'000'000, 600), 101u);
  EXPECT_EQ(hw::cycles_for_ns(168'000'000, 1000), 168u);
  EXPECT_EQ(hw::cycles_for_ns(16'000'000, 1300), 21u);  // HSI fallback: 20.8 -> 21
  EXPECT_EQ(hw::cycles_for_ns(168'000'000, 0), 0u);
  EXPECT_EQ(hw::cycles_per_us(168'000'000), 168u);
  EXPECT_EQ(hw::cycles_per_us(16'000'000), 16u);
  EXPECT_EQ(hw::cycles_per_us(1'500'000), 2u);
}

TEST(CycleWait, ElapsedIsWrapSafe) {
  EXPECT_FALSE(hw::cycles_elapsed(100, 318, 219));
  EXPECT_TRUE(hw::cycles_elapsed(100, 319, 219));
  // Started 100 cycles before the wrap: 219 cycles later the counter reads 119.
  const std::uint32_t start = 0xFFFF'FFFFu - 99;
  EXPECT_FALSE(hw::cycles_elapsed(start, 118, 219));
  EXPECT_TRUE(hw::cycles_elapsed(start, 119, 219));
  // A naive `now >= start + cycles` would already say yes right after the wrap-around of start + cycles.
  EXPECT_FALSE(hw::cycles_elapsed(start, start + 1, 219));
}

TEST(CycleWait, WaitLastsAtLeastTheCyclesAskedAndAtMostOneLoopMore) {
  for (std::uint32_t step : {1u, 3u, 7u}) {
    for (std::uint32_t start : {0u, 0xFFFF'FF00u, 0xFFFF'FFFFu}) {
      FakeCounter c{start, step};
      hw::wait_cycles(c, 219);
      const std::uint64_t waited = c.total - step;  // the last read's own step comes after the check
      EXPECT_GE(waited, 219u) << "step " << step << " start " << start;
      EXPECT_LT(waited, 219u + step) << "step " << step << " start " << start;
    }
  }
}

TEST(CycleWait, ZeroCyclesReturnsAtOnce) {
  FakeCounter c{0, 1};
  hw::wait_cycles(c, 0);
  EXPECT_EQ(c.total, 2u);  // the start read and one check
}

TEST(CycleWait, MicrosecondWaitsLongerThanTheCounterRangeAreSplit) {
  // 60 s at 168 MHz is 1.0e10 cycles, more than 2^32: one wait_cycles could not express it.
  FakeCounter c{0x1234'5678u, 1u << 16};
  hw::wait_us(c, 168'000'000, 60'000'000);
  const std::uint64_t asked = 60'000'000ull * 168;
  EXPECT_GE(c.total, asked);
  EXPECT_LT(c.total, asked + 8 * (1u << 16));  // a few loop steps over, per piece
}

TEST(CycleWait, MicrosecondWaitsScaleWithTheClock) {
  FakeCounter fast{0, 1}, slow{0, 1};
  hw::wait_us(fast, 168'000'000, 20);
  hw::wait_us(slow, 16'000'000, 20);
  EXPECT_GE(fast.total, 20u * 168);
  EXPECT_LT(fast.total, 20u * 168 + 4);
  EXPECT_GE(slow.total, 20u * 16);
  EXPECT_LT(slow.total, 20u * 16 + 4);
}

}  // namespace
}  // namespace magtrack::fw
