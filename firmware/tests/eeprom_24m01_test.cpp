// The 24M01 driver through the real bit-banged engine (one bus) against a simulated 24M01.
#include "drivers/eeprom_24m01.hpp"

#include <gtest/gtest.h>

#include <numeric>
#include <vector>

#include "drivers/parallel_i2c.hpp"
#include "sim/models/fake_clock.hpp"
#include "sim/host/sim_eeprom.hpp"
#include "sim/models/sim_gpio_port.hpp"

namespace magtrack::fw {
namespace {

using drivers::Eeprom24m01;
using hw::EepromStatus;

drivers::ParallelI2cConfig one_bus() {
  drivers::ParallelI2cConfig c;
  c.sda[0] = 1u << 11;
  c.scl[0] = 1u << 10;
  c.stretch_timeout_polls = 50;
  return c;
}

class EepromTest : public ::testing::Test {
 protected:
  EepromTest() { port.attach(chip, 10, 11); }

  std::vector<std::uint8_t> pattern(std::size_t n, unsigned seed) {
    std::vector<std::uint8_t> v(n);
    for (std::size_t i = 0; i < n; ++i) v[i] = static_cast<std::uint8_t>((i * 7 + seed) ^ (i >> 8));
    return v;
  }

  sim::SimGpioPort port;
  sim::NoDelay delay;
  sim::FakeClock clock;
  sim::SimEeprom chip{0, 3};
  const drivers::ParallelI2cConfig bus_config = one_bus();
  drivers::ParallelI2c bus{port, delay, bus_config};
  drivers::Eeprom24m01Config config;
  Eeprom24m01 eeprom{bus, clock, config};
};

TEST_F(EepromTest, WriteThenReadBackAcrossPagesAndThe64KBoundary) {
  const std::uint32_t addr = 0x10000 - 300;  // crosses two page boundaries and bit 16
  const std::vector<std::uint8_t> data = pattern(700, 3);
  ASSERT_EQ(eeprom.write(addr, data.data(), data.size()), EepromStatus::kOk);
  for (std::size_t i = 0; i < data.size(); ++i) ASSERT_EQ(chip.memory()[addr + i], data[i]) << i;
  EXPECT_EQ(chip.write_cycles(), 4u) << "44 + 256 + 256 + 144 bytes: one write cycle per page";
  EXPECT_GT(chip.naks_while_busy(), 0u) << "acknowledge polling waited for each write cycle";
  std::vector<std::uint8_t> back(data.size());
  ASSERT_EQ(eeprom.read(addr, back.data(), back.size()), EepromStatus::kOk);
  EXPECT_EQ(back, data);
}

TEST_F(EepromTest, TopOfMemory) {
  const std::vector<std::uint8_t> data = pattern(16, 9);
  ASSERT_EQ(eeprom.write(Eeprom24m01::kSize - 16, data.data(), 16), EepromStatus::kOk);
  std::vector<std::uint8_t> back(16);
  ASSERT_EQ(eeprom.read(Eeprom24m01::kSize - 16, back.data(), 16), EepromStatus::kOk);
  EXPECT_EQ(back, data);
  EXPECT_EQ(chip.memory()[Eeprom24m01::kSize - 1], data[15]);
  EXPECT_EQ(chip.memory()[0], 0xFF);
}

TEST_F(EepromTest, OutOfRangeIsRefusedWithoutBusTraffic) {
  std::uint8_t b[4] = {};
  const std::size_t writes = port.writes();
  EXPECT_EQ(eeprom.read(Eeprom24m01::kSize - 2, b, 4), EepromStatus::kOutOfRange);
  EXPECT_EQ(eeprom.write(Eeprom24m01::kSize, b, 1), EepromStatus::kOutOfRange);
  EXPECT_EQ(port.writes(), writes);
}

TEST_F(EepromTest, MissingChipIsNoDevice) {
  drivers::Eeprom24m01Config other;
  other.chip_select = 2;  // nobody at 0x54
  Eeprom24m01 absent(bus, clock, other);
  std::uint8_t b[2] = {1, 2};
  EXPECT_EQ(absent.write(0, b, 2), EepromStatus::kNoDevice);
  EXPECT_EQ(absent.read(0, b, 2), EepromStatus::kNoDevice);
}

TEST_F(EepromTest, WriteCycleThatNeverEndsTimesOut) {
  std::uint8_t b[2] = {1, 2};
  ASSERT_EQ(eeprom.write(0, b, 2), EepromStatus::kOk);
  chip.set_busy_forever(true);
  const std::uint32_t start = clock.now_ms();
  EXPECT_EQ(eeprom.write(2, b, 2), EepromStatus::kWriteTimeout);
  EXPECT_GE(clock.now_ms() - start, config.write_timeout_ms);
  EXPECT_LT(clock.now_ms() - start, config.write_timeout_ms + 2);
}

}  // namespace
}  // namespace magtrack::fw
