// Bit timing of the parallel I2C engine: a host model of what the target does per transaction.
//
// The engine runs on the simulated 8-sensor board through the real IST8308 driver (trigger, then
// STAT + 6 data bytes). A timed port and timed waits put every line change on a time axis:
//   * with the code costing nothing, every SCL low/high phase and START/STOP setup/hold must still
//     meet the fast-mode minimums (the waits alone guarantee them, whatever the compiler makes);
//   * with the costs counted in the listing of the compiled engine (arm-none-eabi-objdump of the
//     MinSizeRel image; derivation in firmware/README.md, "Bus timing"), the clock period must stay
//     >= 2.5 us (<= 400 kHz) and one 8-sensor read (trigger + read) is the README's figure.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <vector>

#include "drivers/ist8308.hpp"
#include "drivers/parallel_i2c.hpp"
#include "hw/cycle_wait.hpp"
#include "sim/models/fake_clock.hpp"
#include "sim/models/sim_gpio_port.hpp"
#include "sim/models/sim_ist8308.hpp"

namespace magtrack::fw {
namespace {

constexpr std::uint32_t kCoreHz = 168'000'000;
// The board's waits in cycles, as the target's CycleDelay computes them.
constexpr std::uint32_t kLowCycles = hw::cycles_for_ns(kCoreHz, drivers::kFastModeLowNs);
constexpr std::uint32_t kHighCycles = hw::cycles_for_ns(kCoreHz, drivers::kFastModeHighNs);
static_assert(kLowCycles == 219 && kHighCycles == 168);

// The code the target runs around the waits, from the listing of the compiled engine
// (BasicParallelI2c<Stm32GpioPort, CycleDelay>: write_byte / read_byte bit loops, clock_high,
// scl_low, the inlined CycleDelay waits). "min" counts instructions (each takes >= 1 cycle), "max"
// Cortex-M4 cycles: 2 per load, 4 per taken branch, call or return, 1 + N per push/pop of N
// registers, 1 otherwise, plus the wait loop's 8-cycle granularity. Charged with each wait.
struct Costs {
  std::uint32_t low_code = 0;     // SCL low phase outside the wait: previous fall .. this rise
  std::uint32_t high_code = 0;    // SCL high phase outside the wait: rise .. fall
  std::uint32_t read_byte = 0;    // per byte read: entry/exit, transpose of the 8 samples, stores
  std::uint32_t write_byte = 0;   // per byte written: entry/exit, ACK test
  std::uint32_t transaction = 0;  // write()/write_read() entry, pin masks, rx clearing, finish, driver
};
constexpr Costs kWaitsOnly{};
constexpr Costs kListingMin{23, 19, 0, 0, 0};
constexpr Costs kListingMax{60, 51, 230, 30, 1000};

struct Edge {
  std::uint64_t t;  // cycles
  bool scl, sda;    // levels after the change (SDA of bus 0: all buses move together)
};

// Time advances by the cost of each operation; every level change of SCL or SDA is recorded.
class TimedPort final : public hw::GpioPort {
 public:
  TimedPort(sim::SimGpioPort& port, std::uint64_t& now) : port_(port), now_(now) {}
  hw::PinMask read() override {
    ++ops;
    return port_.read();
  }
  void set_reset(hw::PinMask set, hw::PinMask reset) override {
    ++ops;
    port_.set_reset(set, reset);
    const hw::PinMask l = port_.levels();
    const Edge e{now_, (l & kScl) != 0, (l & kSda) != 0};
    if (edges.empty() || edges.back().scl != e.scl || edges.back().sda != e.sda) edges.push_back(e);
  }
  static constexpr hw::PinMask kScl = 1u << 8;
  static constexpr hw::PinMask kSda = 1u << 0;
  std::vector<Edge> edges;
  std::uint64_t ops = 0;

 private:
  sim::SimGpioPort& port_;
  std::uint64_t& now_;
};

class TimedWaits final : public hw::BitDelay {
 public:
  TimedWaits(const Costs& costs, std::uint64_t& now) : costs_(costs), now_(now) {}
  void wait_low() override {
    now_ += kLowCycles + costs_.low_code;
    ++lows;
  }
  void wait_high() override {
    now_ += kHighCycles + costs_.high_code;
    ++highs;
  }
  std::uint64_t lows = 0, highs = 0;

 private:
  const Costs& costs_;
  std::uint64_t& now_;
};

// The 8-sensor board with the real engine and driver on the timed port.
struct Board {
  explicit Board(const Costs& c) : costs(c) {
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
      sensors[b] = std::make_unique<sim::SimIst8308>();
      sim.attach(*sensors[b], 8, static_cast<unsigned>(b));
    }
  }
  static drivers::ParallelI2cConfig bus_config() {
    drivers::ParallelI2cConfig cfg;
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
      cfg.sda[b] = static_cast<hw::PinMask>(1u << b);
      cfg.scl[b] = TimedPort::kScl;
    }
    return cfg;
  }
  Costs costs;
  std::uint64_t now = 0;
  sim::SimGpioPort sim;
  std::array<std::unique_ptr<sim::SimIst8308>, hw::kMaxBuses> sensors;
  const drivers::ParallelI2cConfig config = bus_config();
  TimedPort port{sim, now};
  TimedWaits waits{costs, now};
  drivers::ParallelI2c i2c{port, waits, config};
  sim::FakeClock clock;
  drivers::Ist8308Config sensor_cfg{};
  drivers::Ist8308Array array{i2c, clock, sensor_cfg};

  // One sampling tick's bus work: read STAT + data of all 8 sensors, then trigger the next.
  // Returns its duration in cycles; the edges of just that work are left in port.edges.
  std::uint64_t tick() {
    port.edges.clear();
    port.ops = 0;
    waits.lows = waits.highs = 0;
    const std::uint64_t t0 = now;
    now += costs.transaction;
    hw::MagneticSamples out{};
    EXPECT_FALSE(array.read(out).any());
    now += costs.transaction;
    EXPECT_FALSE(array.trigger().any());
    const std::uint64_t bytes_read = 7, bytes_written = 3 + 3;  // addr, STAT ptr, addr | addr, CNTL2, mode
    now += bytes_read * costs.read_byte + bytes_written * costs.write_byte;
    return now - t0;
  }
};

void init_and_arm(Board& b) {
  ASSERT_EQ(b.array.init(drivers::ist8308::Range::k500uT).all(), 0);
  ASSERT_EQ(b.array.sensor_map(), 0xFF);
  ASSERT_FALSE(b.array.trigger().any());
}

double us(std::uint64_t cycles) { return static_cast<double>(cycles) * 1e6 / kCoreHz; }

TEST(I2cTiming, FastModeMinimumsHoldFromTheWaitsAlone) {
  Board b(kWaitsOnly);
  init_and_arm(b);
  b.tick();
  const std::vector<Edge>& e = b.port.edges;
  ASSERT_GT(e.size(), 200u);
  std::uint64_t min_low = ~0ull, min_high = ~0ull, min_start_hold = ~0ull, min_stop_setup = ~0ull,
                min_restart_setup = ~0ull;
  std::uint64_t scl_rise = 0, scl_fall = 0, sda_fall_high = 0;
  unsigned starts = 0, stops = 0;
  for (std::size_t i = 1; i < e.size(); ++i) {
    const Edge& p = e[i - 1];
    const Edge& c = e[i];
    if (p.scl && !c.scl) {  // SCL falls
      if (scl_rise != 0) min_high = std::min(min_high, c.t - scl_rise);
      if (sda_fall_high != 0) min_start_hold = std::min(min_start_hold, c.t - sda_fall_high);
      sda_fall_high = 0;
      scl_fall = c.t;
    } else if (!p.scl && c.scl) {  // SCL rises
      if (scl_fall != 0) min_low = std::min(min_low, c.t - scl_fall);
      scl_rise = c.t;
    } else if (c.scl && p.sda && !c.sda) {  // START (or repeated START): SDA falls while SCL is high
      ++starts;
      sda_fall_high = c.t;
      if (scl_rise != 0) min_restart_setup = std::min(min_restart_setup, c.t - scl_rise);
    } else if (c.scl && !p.sda && c.sda) {  // STOP: SDA rises while SCL is high
      ++stops;
      min_stop_setup = std::min(min_stop_setup, c.t - scl_rise);
    }
  }
  EXPECT_EQ(starts, 3u);  // read: START + repeated START; trigger: START
  EXPECT_EQ(stops, 2u);
  EXPECT_GE(us(min_low), 1.3);
  EXPECT_GE(us(min_high), 0.6);
  EXPECT_GE(us(min_start_hold), 0.6);
  EXPECT_GE(us(min_restart_setup), 0.6);
  EXPECT_GE(us(min_stop_setup), 0.6);
}

std::uint64_t min_clock_period(const std::vector<Edge>& e) {
  std::uint64_t min_period = ~0ull, last_rise = 0;
  for (std::size_t i = 1; i < e.size(); ++i)
    if (!e[i - 1].scl && e[i].scl) {
      if (last_rise != 0) min_period = std::min(min_period, e[i].t - last_rise);
      last_rise = e[i].t;
    }
  return min_period;
}

TEST(I2cTiming, TheClockStaysAtOrBelow400kHzWithTheFewestCyclesTheCodeCanTake) {
  Board b(kListingMin);
  init_and_arm(b);
  b.tick();
  EXPECT_GE(us(min_clock_period(b.port.edges)), 2.5) << "SCL above 400 kHz";
}

TEST(I2cTiming, OneEightSensorReadFitsIn400usWithTheMostCyclesTheCodeCanTake) {
  Board b(kListingMax);
  init_and_arm(b);
  const std::uint64_t cycles = b.tick();
  // What the engine does per tick: the bus clocks (9 per byte: 6 written + 7 read bytes = 117) with
  // one low and one high wait each, plus START (1 low + 1 high), repeated START (1 low + 2 high) and
  // STOP (2 low + 1 high) waits.
  EXPECT_EQ(b.waits.lows, 117u + 2 * (1 + 2) + 1);
  EXPECT_EQ(b.waits.highs, 117u + 2 * (1 + 1) + 2);
  const double t = us(cycles);
  EXPECT_LE(t, 400.0) << "one 8-sensor read takes " << t << " us";
  std::printf("one 8-sensor tick (read + trigger), upper bound: %llu cycles = %.1f us; %llu port ops, %llu + %llu waits\n",
              static_cast<unsigned long long>(cycles), t, static_cast<unsigned long long>(b.port.ops),
              static_cast<unsigned long long>(b.waits.lows), static_cast<unsigned long long>(b.waits.highs));
}

TEST(I2cTiming, LowerBoundOfTheRead) {
  Board b(kListingMin);
  init_and_arm(b);
  const double t = us(b.tick());
  EXPECT_GE(t, 117 * 2.5);  // 117 clocks at 400 kHz at the very least
  std::printf("one 8-sensor tick (read + trigger), lower bound: %.1f us\n", t);
}

}  // namespace
}  // namespace magtrack::fw
