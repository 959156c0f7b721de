// The IST8308 driver at the transaction level (tests/fake_i2c_buses.hpp): which transactions it sends
// to which buses, and what it makes of faults injected on one bus in one transaction. The register
// behaviour the driver relies on (WAI, SRST that clears after some reads, ACTR's suspend bit, a
// trigger that makes data ready) is modelled with the fake's hooks; the bit-level tests
// (ist8308_test.cpp) run the same driver over the real parallel I2C engine.
#include <gtest/gtest.h>

#include <array>

#include "drivers/ist8308.hpp"
#include "tests/fake_i2c_buses.hpp"
#include "sim/models/fake_clock.hpp"

namespace magtrack::fw {
namespace {

namespace ist = drivers::ist8308;
using testing::FakeI2cBuses;

class Ist8308Transactions : public ::testing::Test {
 protected:
  // An IST8308 on each bus of `buses`: WAI 0x08, suspended with another ACTR bit set, and a soft
  // reset that reads back SRST = 1 for `reset_reads` polls.
  void populate(hw::BusMask buses, unsigned reset_reads = 3) {
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
      if ((buses & (1u << b)) == 0) continue;
      FakeI2cBuses::Device& d = i2c.attach(b, ist::kAddress);
      d.regs[ist::reg::kWai] = ist::kDeviceId;
      d.regs[ist::reg::kActr] = ist::kActrSuspend | 0x04;
      reset_polls[b] = reset_reads;
    }
    i2c.on_write = [this](std::size_t b, std::uint8_t reg, std::uint8_t value) {
      if (reg == ist::reg::kCntl3 && (value & ist::kSoftReset) != 0) resetting[b] = reset_polls[b];
      if (reg == ist::reg::kCntl2 && value == ist::kModeSingle) measure(b);
    };
    i2c.on_read = [this](std::size_t b, std::uint8_t reg, std::uint8_t& value) {
      FakeI2cBuses::Device& d = i2c.device(b);
      if (reg == ist::reg::kCntl3) {
        value = resetting[b] > 0 ? ist::kSoftReset : 0;
        if (resetting[b] > 0 && resetting[b] != kForever) --resetting[b];
      }
      if (reg == ist::reg::kDataXL + 5) d.regs[ist::reg::kStat] = 0;  // reading the data clears DRDY/DOR
    };
  }
  // A finished measurement: x = 100 b + 1, y = -(100 b + 2), z = 100 b + 3 counts; DOR when the last
  // one was not read.
  void measure(std::size_t b) {
    FakeI2cBuses::Device& d = i2c.device(b);
    const auto put = [&](std::uint8_t reg, int v) {
      d.regs[reg] = static_cast<std::uint8_t>(v & 0xFF);
      d.regs[reg + 1u] = static_cast<std::uint8_t>((v >> 8) & 0xFF);
    };
    const int base = 100 * static_cast<int>(b);
    put(ist::reg::kDataXL, base + 1);
    put(ist::reg::kDataXL + 2, -(base + 2));
    put(ist::reg::kDataXL + 4, base + 3);
    const bool unread = (d.regs[ist::reg::kStat] & ist::kStatDrdy) != 0;
    d.regs[ist::reg::kStat] = static_cast<std::uint8_t>(ist::kStatDrdy | (unread ? ist::kStatDor : 0));
  }

  static constexpr unsigned kForever = ~0u;
  FakeI2cBuses i2c;
  sim::FakeClock clock;
  drivers::Ist8308Config config;
  drivers::Ist8308Array sensors{i2c, clock, config};
  std::array<unsigned, hw::kMaxBuses> reset_polls{}, resetting{};
};

TEST_F(Ist8308Transactions, InitProbesEveryBusAtOnceAndConfiguresTheIst8308sFound) {
  populate(0b0010'0101);
  i2c.attach(3, ist::kAddress).regs[ist::reg::kWai] = 0x11;  // another chip at the same address
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k200uT);
  EXPECT_EQ(sensors.sensor_map(), 0b0010'0101);
  EXPECT_EQ(e.wrong_id, 0b0000'1000);
  EXPECT_EQ(e.absent, 0b1101'0010);
  EXPECT_EQ(e.verify_failed, 0);
  // The first transaction: WAI on all eight buses at once.
  ASSERT_FALSE(i2c.log.empty());
  EXPECT_TRUE(i2c.log[0].read);
  EXPECT_EQ(i2c.log[0].buses, 0xFF);
  EXPECT_EQ(i2c.log[0].tx, (std::vector<std::uint8_t>{ist::reg::kWai}));
  // From then on only the IST8308s are addressed, all together.
  for (std::size_t t = 1; t < i2c.log.size(); ++t) EXPECT_EQ(i2c.log[t].buses & ~0b0010'0101, 0) << t;
  for (std::size_t b : {0u, 2u, 5u}) {
    const auto& r = i2c.device(b).regs;
    EXPECT_EQ(r[ist::reg::kActr], 0x04) << "suspend cleared, the other bit kept";
    EXPECT_EQ(r[ist::reg::kCntl4], 1) << "200 uT";
    EXPECT_EQ(r[ist::reg::kOsrCntl], ist::osr_register(ist::Osr::k8));
    EXPECT_EQ(r[ist::reg::kCntl2], ist::kModeStandby);
    EXPECT_EQ(resetting[b], 0u) << "the reset was polled until SRST cleared";
  }
  EXPECT_EQ(i2c.count(0, true, ist::reg::kCntl3), 4u) << "three polls reading 1, one reading 0";
  EXPECT_EQ(clock.now_ms(), 3u) << "a millisecond between polls";
}

TEST_F(Ist8308Transactions, ASensorWhoseResetNeverEndsIsLeftOutAfterABoundedWait) {
  populate(0x0F);
  reset_polls[2] = kForever;
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k500uT);
  EXPECT_EQ(sensors.sensor_map(), 0x0B);
  EXPECT_EQ(e.verify_failed, 0x04);
  EXPECT_EQ(clock.now_ms(), ist::kResetMaxMs) << "polled once a millisecond for the 50 ms the part may take";
  EXPECT_EQ(i2c.count(2, true, ist::reg::kCntl3), ist::kResetMaxMs + 1);
  EXPECT_EQ(i2c.count(0, true, ist::reg::kCntl3), 4u) << "the others stop being polled when done";
}

TEST_F(Ist8308Transactions, ATimeoutDuringTheProbeIsABusFaultOfThatBusOnly) {
  populate(0x0F);
  i2c.fail(1, FakeI2cBuses::Fault::kTimeout, 1);
  i2c.fail(3, FakeI2cBuses::Fault::kStuck, 1);
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k500uT);
  EXPECT_EQ(e.bus_fault, 0x0A);
  EXPECT_EQ(e.absent, 0xF0);
  EXPECT_EQ(sensors.sensor_map(), 0x05);
}

TEST_F(Ist8308Transactions, TriggerAndReadAreOneTransactionEachWithPerBusResults) {
  populate(0x0F);
  ASSERT_EQ(sensors.init(ist::Range::k500uT).all(), 0xF0) << "only buses 4..7 are empty";
  ASSERT_EQ(sensors.sensor_map(), 0x0F);
  i2c.log.clear();
  ASSERT_FALSE(sensors.trigger().any());
  ASSERT_EQ(i2c.log.size(), 1u);
  EXPECT_FALSE(i2c.log[0].read);
  EXPECT_EQ(i2c.log[0].buses, 0x0F);
  EXPECT_EQ(i2c.log[0].tx, (std::vector<std::uint8_t>{ist::reg::kCntl2, ist::kModeSingle}));

  i2c.fail(1, FakeI2cBuses::Fault::kTimeout, 1);  // the read times out on bus 1
  hw::MagneticSamples s{};
  const hw::MagnetometerErrors e = sensors.read(s);
  ASSERT_EQ(i2c.log.size(), 2u);
  EXPECT_TRUE(i2c.log[1].read);
  EXPECT_EQ(i2c.log[1].buses, 0x0F);
  EXPECT_EQ(i2c.log[1].tx, (std::vector<std::uint8_t>{ist::reg::kStat}));
  EXPECT_EQ(i2c.log[1].nrx, 7u) << "STAT and the six data bytes in one read";
  EXPECT_EQ(e.bus_fault, 0x02);
  EXPECT_EQ(e.not_ready, 0);
  for (std::size_t b : {0u, 2u, 3u}) {
    EXPECT_EQ(s[b].x, 100 * static_cast<int>(b) + 1) << b;
    EXPECT_EQ(s[b].y, -(100 * static_cast<int>(b) + 2)) << b;
    EXPECT_EQ(s[b].z, 100 * static_cast<int>(b) + 3) << b;
  }
}

TEST_F(Ist8308Transactions, ANackedTriggerMakesThatSensorNotReadyAndAnUnreadMeasurementIsAnOverrun) {
  populate(0x07);
  ASSERT_EQ(sensors.init(ist::Range::k500uT).all(), 0xF8) << "only buses 3..7 are empty";
  ASSERT_EQ(sensors.sensor_map(), 0x07);
  ASSERT_FALSE(sensors.trigger().any());
  hw::MagneticSamples s{};
  ASSERT_FALSE(sensors.read(s).any());
  // Bus 2 misses the next trigger, but still holds data ready from a measurement of its own (below):
  // the driver does not pass it off as this slot's.
  i2c.fail(2, FakeI2cBuses::Fault::kNack, 1);
  EXPECT_EQ(sensors.trigger().absent, 0x04);
  measure(2);
  hw::MagnetometerErrors e = sensors.read(s);
  EXPECT_EQ(e.not_ready, 0x04);
  EXPECT_EQ(e.absent, 0);
  // Two measurements on bus 0 before a read: STAT says DOR, and the driver counts it.
  ASSERT_FALSE(sensors.trigger().any());
  measure(0);
  e = sensors.read(s);
  EXPECT_EQ(e.all(), 0);
  EXPECT_EQ(sensors.data_overruns(), 1u);
}

}  // namespace
}  // namespace magtrack::fw
