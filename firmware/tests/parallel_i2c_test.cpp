// The parallel bit-banged I2C engine against simulated open-drain lines and bit-level I2C slaves.
#include "drivers/parallel_i2c.hpp"

#include <gtest/gtest.h>

#include <array>
#include <memory>

#include "sim/models/sim_gpio_port.hpp"
#include "sim/models/sim_ist8308.hpp"
#include "sim/models/sim_register_device.hpp"

namespace magtrack::fw {
namespace {

using drivers::ParallelI2c;
using drivers::ParallelI2cConfig;
using sim::SimRegisterDevice;

constexpr std::uint8_t kAddr = 0x0C;
constexpr unsigned kSclPin = 8;

ParallelI2cConfig shared_scl_config() {
  ParallelI2cConfig c;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    c.sda[b] = static_cast<hw::PinMask>(1u << b);
    c.scl[b] = static_cast<hw::PinMask>(1u << kSclPin);
  }
  c.stretch_timeout_polls = 50;
  return c;
}

class ParallelI2cTest : public ::testing::Test {
 protected:
  void attach(std::size_t bus, std::uint8_t addr = kAddr) {
    devices[bus] = std::make_unique<SimRegisterDevice>(addr);
    port.attach(*devices[bus], kSclPin, static_cast<unsigned>(bus));
  }
  void attach_all() {
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) attach(b);
  }

  sim::SimGpioPort port;
  sim::NoDelay delay;
  ParallelI2cConfig config = shared_scl_config();
  ParallelI2c i2c{port, delay, config};
  std::array<std::unique_ptr<SimRegisterDevice>, hw::kMaxBuses> devices;
};

TEST_F(ParallelI2cTest, WiredBusesFollowTheConfig) {
  EXPECT_EQ(i2c.wired(), 0xFF);
  ParallelI2cConfig three;
  three.sda = {1, 2, 4};
  three.scl = {0x100, 0x100, 0x100};
  ParallelI2c small(port, delay, three);
  EXPECT_EQ(small.wired(), 0x07);
}

TEST_F(ParallelI2cTest, WriteReachesEveryDeviceAtOnce) {
  attach_all();
  const std::uint8_t data[] = {0x30, 0xA5, 0x5A, 0x00, 0xFF};
  const hw::I2cResult r = i2c.write(0xFF, kAddr, data, sizeof data);
  EXPECT_EQ(r.ok, 0xFF);
  EXPECT_EQ(r.failed(), 0);
  for (const auto& d : devices) {
    EXPECT_EQ(d->reg(0x30), 0xA5);
    EXPECT_EQ(d->reg(0x31), 0x5A);
    EXPECT_EQ(d->reg(0x32), 0x00);
    EXPECT_EQ(d->reg(0x33), 0xFF);
    EXPECT_EQ(d->stops(), 1u);
  }
  EXPECT_EQ(port.levels() & 0x1FF, 0x1FF) << "lines must be released (idle) after STOP";
}

TEST_F(ParallelI2cTest, ReadGivesEachBusItsOwnBytes) {
  attach_all();
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    for (std::uint8_t r = 0; r < 4; ++r)
      devices[b]->set_reg(static_cast<std::uint8_t>(0x10 + r), static_cast<std::uint8_t>(0x11 * b + 37 * r + 1));
  const std::uint8_t reg = 0x10;
  std::array<std::uint8_t, hw::kMaxBuses * 4> rx{};
  const std::size_t reads_before = port.reads();
  const hw::I2cResult r = i2c.write_read(0xFF, kAddr, &reg, 1, rx.data(), 4);
  EXPECT_EQ(r.ok, 0xFF);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    for (std::size_t i = 0; i < 4; ++i)
      EXPECT_EQ(rx[b * 4 + i], static_cast<std::uint8_t>(0x11 * b + 37 * i + 1)) << "bus " << b << " byte " << i;
  // 2 address bytes + 1 register + 4 data bytes: well under 2 port reads per bit for all 8 buses together.
  EXPECT_LT(port.reads() - reads_before, 2u * 9u * 7u + 10u);
}

TEST_F(ParallelI2cTest, EightBusesCostTheSameBusCyclesAsOne) {
  attach_all();
  const std::uint8_t reg = 0x10;
  std::array<std::uint8_t, hw::kMaxBuses * 6> rx{};
  const std::size_t w0 = port.writes(), r0 = port.reads();
  ASSERT_EQ(i2c.write_read(0x01, kAddr, &reg, 1, rx.data(), 6).ok, 0x01);
  const std::size_t one_writes = port.writes() - w0, one_reads = port.reads() - r0;
  const std::size_t w1 = port.writes(), r1 = port.reads();
  ASSERT_EQ(i2c.write_read(0xFF, kAddr, &reg, 1, rx.data(), 6).ok, 0xFF);
  EXPECT_EQ(port.writes() - w1, one_writes) << "all SDA lines move in the same BSRR writes";
  EXPECT_EQ(port.reads() - r1, one_reads) << "all buses are sampled by the same IDR reads";
}

TEST_F(ParallelI2cTest, MissingDeviceIsReportedAsNakAndOthersStillWork) {
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if (b != 2 && b != 5) attach(b);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if (devices[b]) devices[b]->set_reg(0x00, static_cast<std::uint8_t>(0xC0 + b));
  const std::uint8_t reg = 0x00;
  std::array<std::uint8_t, hw::kMaxBuses> rx{};
  const hw::I2cResult r = i2c.write_read(0xFF, kAddr, &reg, 1, rx.data(), 1);
  EXPECT_EQ(r.nacked, 0x24);
  EXPECT_EQ(r.ok, 0xDB);
  EXPECT_EQ(r.timeout, 0);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    EXPECT_EQ(rx[b], (b == 2 || b == 5) ? 0 : 0xC0 + b);
}

TEST_F(ParallelI2cTest, WrongAddressNaks) {
  attach_all();
  const std::uint8_t data[] = {0x00};
  const hw::I2cResult r = i2c.write(0xFF, 0x0D, data, 1);
  EXPECT_EQ(r.nacked, 0xFF);
  EXPECT_EQ(r.ok, 0);
}

TEST_F(ParallelI2cTest, DataNakDropsOnlyThatBus) {
  attach_all();
  devices[6]->set_nak_data(true);
  const std::uint8_t data[] = {0x40, 0x12};
  const hw::I2cResult r = i2c.write(0xFF, kAddr, data, 2);
  EXPECT_EQ(r.nacked, 0x40);
  EXPECT_EQ(r.ok, 0xBF);
  EXPECT_EQ(devices[0]->reg(0x40), 0x12);
  EXPECT_EQ(devices[6]->reg(0x40), 0x00);
}

TEST_F(ParallelI2cTest, OnlyRequestedBusesTakePart) {
  attach_all();
  const std::uint8_t data[] = {0x01, 0x77};
  const hw::I2cResult r = i2c.write(0x05, kAddr, data, 2);
  EXPECT_EQ(r.ok, 0x05);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) EXPECT_EQ(devices[b]->reg(0x01), (b == 0 || b == 2) ? 0x77 : 0);
}

TEST_F(ParallelI2cTest, ShortClockStretchingIsWaitedFor) {
  attach_all();
  devices[3]->set_stretch(20);  // below the 50-poll timeout
  const std::uint8_t data[] = {0x02, 0x99, 0x98};
  const hw::I2cResult r = i2c.write(0xFF, kAddr, data, 3);
  EXPECT_EQ(r.ok, 0xFF);
  EXPECT_EQ(devices[3]->reg(0x03), 0x98);
}

TEST_F(ParallelI2cTest, SclHeldLowTimesOutInsteadOfHanging) {
  attach_all();
  devices[1]->set_hold_scl(true);  // shared SCL: every bus on it is blocked
  const std::uint8_t data[] = {0x02, 0x99};
  const hw::I2cResult r = i2c.write(0xFF, kAddr, data, 2);
  EXPECT_EQ(r.timeout, 0xFF);
  EXPECT_EQ(r.ok, 0);
  EXPECT_LT(port.reads(), 200u);
}

TEST(ParallelI2cPerBusScl, StretchTimeoutHitsOnlyThatBus) {
  sim::SimGpioPort port;
  sim::NoDelay delay;
  ParallelI2cConfig c;
  for (std::size_t b = 0; b < 4; ++b) {
    c.sda[b] = static_cast<hw::PinMask>(1u << (2 * b));
    c.scl[b] = static_cast<hw::PinMask>(1u << (2 * b + 1));
  }
  c.stretch_timeout_polls = 30;
  ParallelI2c i2c(port, delay, c);
  std::array<std::unique_ptr<SimRegisterDevice>, 4> d;
  for (unsigned b = 0; b < 4; ++b) {
    d[b] = std::make_unique<SimRegisterDevice>(kAddr);
    port.attach(*d[b], 2 * b + 1, 2 * b);
  }
  d[2]->set_hold_scl(true);
  const std::uint8_t data[] = {0x05, 0x42};
  const hw::I2cResult r = i2c.write(0x0F, kAddr, data, 2);
  EXPECT_EQ(r.timeout, 0x04);
  EXPECT_EQ(r.ok, 0x0B);
  EXPECT_EQ(d[0]->reg(0x05), 0x42);
  EXPECT_EQ(d[3]->reg(0x05), 0x42);
}

// The board's layout (bus b's SDA on pin b) takes the transpose path; any other layout the per-bus
// loop. Both must give every bus its own bytes, including bytes with a single bit set or clear.
TEST(ParallelI2cPinLayout, ScrambledSdaPinsReadEachBusItsOwnBytes) {
  sim::SimGpioPort port;
  sim::NoDelay delay;
  ParallelI2cConfig c;
  constexpr unsigned kScl = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    c.sda[b] = static_cast<hw::PinMask>(1u << (15 - b));  // bus 0 on pin 15 ... bus 7 on pin 8
    c.scl[b] = static_cast<hw::PinMask>(1u << kScl);
  }
  c.stretch_timeout_polls = 30;
  ParallelI2c i2c(port, delay, c);
  std::array<std::unique_ptr<SimRegisterDevice>, hw::kMaxBuses> d;
  for (unsigned b = 0; b < hw::kMaxBuses; ++b) {
    d[b] = std::make_unique<SimRegisterDevice>(kAddr);
    port.attach(*d[b], kScl, 15 - b);
    d[b]->set_reg(0x40, static_cast<std::uint8_t>(1u << b));
    d[b]->set_reg(0x41, static_cast<std::uint8_t>(~(1u << b)));
    d[b]->set_reg(0x42, static_cast<std::uint8_t>(0x3C ^ (b * 0x29)));
  }
  const std::uint8_t reg = 0x40;
  std::array<std::uint8_t, hw::kMaxBuses * 3> rx{};
  ASSERT_EQ(i2c.write_read(0xFF, kAddr, &reg, 1, rx.data(), 3).ok, 0xFF);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    EXPECT_EQ(rx[b * 3 + 0], static_cast<std::uint8_t>(1u << b)) << "bus " << b;
    EXPECT_EQ(rx[b * 3 + 1], static_cast<std::uint8_t>(~(1u << b))) << "bus " << b;
    EXPECT_EQ(rx[b * 3 + 2], static_cast<std::uint8_t>(0x3C ^ (b * 0x29))) << "bus " << b;
  }
}

TEST_F(ParallelI2cTest, SingleBitBytesSurviveTheTranspose) {
  attach_all();
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    devices[b]->set_reg(0x40, static_cast<std::uint8_t>(0x80u >> b));
    devices[b]->set_reg(0x41, static_cast<std::uint8_t>(~(0x80u >> b)));
  }
  const std::uint8_t reg = 0x40;
  std::array<std::uint8_t, hw::kMaxBuses * 2> rx{};
  ASSERT_EQ(i2c.write_read(0xFF, kAddr, &reg, 1, rx.data(), 2).ok, 0xFF);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    EXPECT_EQ(rx[b * 2], static_cast<std::uint8_t>(0x80u >> b)) << "bus " << b;
    EXPECT_EQ(rx[b * 2 + 1], static_cast<std::uint8_t>(~(0x80u >> b))) << "bus " << b;
  }
}

TEST_F(ParallelI2cTest, SdaStuckLowIsReportedAsStuck) {
  attach_all();
  devices[4]->set_hold_sda(true);
  const std::uint8_t data[] = {0x02, 0x11};
  const hw::I2cResult r = i2c.write(0xFF, kAddr, data, 2);
  EXPECT_EQ(r.stuck, 0x10);
  EXPECT_EQ(r.ok, 0xEF);
  EXPECT_EQ(devices[0]->reg(0x02), 0x11);
  EXPECT_EQ(devices[4]->reg(0x02), 0x00);
}

TEST_F(ParallelI2cTest, ReadWithoutRegisterPhaseContinuesFromPointer) {
  attach(0);
  devices[0]->set_reg(0x20, 0xAB);
  devices[0]->set_reg(0x21, 0xCD);
  const std::uint8_t reg = 0x20;
  ASSERT_EQ(i2c.write(0x01, kAddr, &reg, 1).ok, 0x01);
  std::array<std::uint8_t, hw::kMaxBuses * 2> rx{};
  const hw::I2cResult r = i2c.write_read(0x01, kAddr, nullptr, 0, rx.data(), 2);
  EXPECT_EQ(r.ok, 0x01);
  EXPECT_EQ(rx[0], 0xAB);
  EXPECT_EQ(rx[1], 0xCD);
}

}  // namespace
}  // namespace magtrack::fw

namespace magtrack::fw {
namespace {

// The simulated port has a fixed table (no heap, it also runs in the QEMU image): a device beyond it
// is refused, not silently lost.
TEST(SimGpioPort, RefusesADeviceBeyondItsTable) {
  sim::SimGpioPort port;
  sim::SimIst8308 devices[sim::SimGpioPort::kMaxDevices + 1];
  for (std::size_t i = 0; i < sim::SimGpioPort::kMaxDevices; ++i)
    EXPECT_TRUE(port.attach(devices[i], 0, static_cast<unsigned>(i % 16)));
  EXPECT_FALSE(port.attach(devices[sim::SimGpioPort::kMaxDevices], 0, 1));
  EXPECT_EQ(port.devices(), sim::SimGpioPort::kMaxDevices);
}

}  // namespace
}  // namespace magtrack::fw
