// The IST8308 driver, through the real parallel I2C engine, against simulated IST8308 register models.
#include "drivers/ist8308.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "sim/host/sim_sensor_board.hpp"

namespace magtrack::fw {
namespace {

using drivers::Ist8308Array;
using drivers::Ist8308Config;
using hw::MagneticSamples;
namespace ist = drivers::ist8308;

class Ist8308Test : public ::testing::Test {
 protected:
  sim::SimSensorBoard board;
  Ist8308Config config;
  Ist8308Array sensors{board.i2c, board.clock, config};

  // Populates `buses`, runs init and checks that exactly those sensors were mapped.
  void init_with(hw::BusMask buses, ist::Range range = ist::Range::k500uT) {
    board.populate(buses);
    const hw::MagnetometerErrors e = sensors.init(range);
    ASSERT_EQ(sensors.sensor_map(), buses);
    ASSERT_EQ(e.absent, static_cast<hw::BusMask>(~buses)) << "unpopulated buses are reported absent";
    ASSERT_EQ(e.all() & buses, 0);
  }
};

TEST_F(Ist8308Test, InitMapsAllEightSensorsAndConfiguresThem) {
  board.populate(0xFF);
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k200uT);
  EXPECT_FALSE(e.any());
  EXPECT_EQ(sensors.sensor_map(), 0xFF);
  EXPECT_EQ(sensors.sensor_count(), 8u);
  for (const auto& s : board.sensors) {
    EXPECT_EQ(s->soft_resets(), 1u);
    EXPECT_EQ(s->reg(ist::reg::kCntl4), 0x01);
    EXPECT_EQ(s->reg(ist::reg::kOsrCntl), 0x1B);  // OSR 8 on both fields
    EXPECT_EQ(s->reg(ist::reg::kCntl1), 0x00);
    EXPECT_EQ(s->reg(ist::reg::kCntl2), ist::kModeStandby);
  }
  EXPECT_GE(board.clock.now_ms(), sim::SimSensorBoard::kSensorResetMs) << "waited for the soft reset";
  EXPECT_LE(board.clock.now_ms(), sim::SimSensorBoard::kSensorResetMs + 1) << "and not longer (SRST polled)";
}

// The old driver waited a fixed 5 ms: a part that takes 20 ms would have lost its configuration.
TEST_F(Ist8308Test, ASoftResetLongerThanAFixedWaitIsPolledUntilDone) {
  board.populate(0xFF);
  board.sensors[2]->set_reset_ms(20);
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k200uT);
  EXPECT_FALSE(e.any());
  EXPECT_EQ(sensors.sensor_map(), 0xFF);
  EXPECT_EQ(board.sensors[2]->reg(ist::reg::kCntl4), 0x01);
  EXPECT_GE(board.clock.now_ms(), 20u);
  EXPECT_LE(board.clock.now_ms(), 21u);
}

TEST_F(Ist8308Test, ASoftResetThatNeverFinishesIsReportedAfter50ms) {
  board.populate(0xFF);
  board.sensors[5]->set_reset_stuck(true);
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k500uT);
  EXPECT_EQ(e.verify_failed, 0x20);
  EXPECT_EQ(sensors.sensor_map(), 0xDF);
  EXPECT_GE(board.clock.now_ms(), ist::kResetMaxMs);
  EXPECT_LE(board.clock.now_ms(), ist::kResetMaxMs + 1) << "bounded";
}

TEST_F(Ist8308Test, APartThatComesUpSuspendedIsWokenAndItsOtherActrBitsKept) {
  board.populate(0xFF);
  board.sensors[1]->set_reset_actr(ist::kActrSuspend | 0x80);
  board.sensors[6]->set_reset_actr(ist::kActrSuspend);
  ASSERT_FALSE(sensors.init(ist::Range::k500uT).any());
  EXPECT_EQ(board.sensors[1]->reg(ist::reg::kActr), 0x80);
  EXPECT_EQ(board.sensors[6]->reg(ist::reg::kActr), 0x00);
  for (auto& s : board.sensors) s->set_field_ut(10.0, -20.0, 30.0);
  ASSERT_FALSE(sensors.trigger().any());
  board.clock.advance_ms(sensors.conversion_ms());
  MagneticSamples out{};
  ASSERT_FALSE(sensors.read(out).any()) << "a suspended part would not have measured";
  EXPECT_EQ(out[1].x, board.sensors[1]->counts_for(10.0));
  EXPECT_EQ(out[6].z, board.sensors[6]->counts_for(30.0));
}

TEST_F(Ist8308Test, ASuspendBitThatDoesNotClearIsReported) {
  board.populate(0xFF);
  board.sensors[4]->set_reset_actr(ist::kActrSuspend);
  board.sensors[4]->set_ignore_writes_to(ist::reg::kActr);
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k500uT);
  EXPECT_EQ(e.verify_failed, 0x10);
  EXPECT_EQ(sensors.sensor_map(), 0xEF);
}

TEST_F(Ist8308Test, DataOverrunsAreCounted) {
  init_with(0xFF);
  auto measure = [this] {
    ASSERT_FALSE(sensors.trigger().any());
    board.clock.advance_ms(sensors.conversion_ms());
  };
  MagneticSamples out{};
  measure();
  ASSERT_FALSE(sensors.read(out).any());
  EXPECT_EQ(sensors.data_overruns(), 0u);
  measure();
  measure();  // the first of these two was never read: DOR on every sensor
  ASSERT_FALSE(sensors.read(out).any()) << "the newest measurement is still good";
  EXPECT_EQ(sensors.data_overruns(), 8u);
  measure();
  ASSERT_FALSE(sensors.read(out).any());
  EXPECT_EQ(sensors.data_overruns(), 8u) << "reading the data clears DOR";
}

TEST_F(Ist8308Test, SensorMapHasOnlyConnectedSensorsAndErrorsNameTheOthers) {
  board.populate(0b1011'0110);
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k500uT);
  EXPECT_EQ(sensors.sensor_map(), 0b1011'0110);
  EXPECT_EQ(sensors.sensor_count(), 5u);
  EXPECT_EQ(e.absent, 0b0100'1001);
  EXPECT_EQ(e.wrong_id, 0);
  EXPECT_FALSE(e.no_sensors);
}

TEST_F(Ist8308Test, WrongWhoAmIIsLeftOutOfTheMap) {
  board.populate(0xFF);
  board.sensors[3]->set_who_am_i(0x10);  // e.g. some other part at 0x0C
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k500uT);
  EXPECT_EQ(e.wrong_id, 0x08);
  EXPECT_EQ(sensors.sensor_map(), 0xF7);
  EXPECT_EQ(board.sensors[3]->soft_resets(), 0u);
}

TEST_F(Ist8308Test, ConfigurationThatDoesNotStickIsReported) {
  board.populate(0x0F);
  board.sensors[1]->set_ignore_writes_to(ist::reg::kCntl4);
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k200uT);
  EXPECT_EQ(e.verify_failed, 0x02);
  EXPECT_EQ(sensors.sensor_map(), 0x0D);
}

TEST_F(Ist8308Test, NoSensorsAtAll) {
  const hw::MagnetometerErrors e = sensors.init(ist::Range::k500uT);
  EXPECT_TRUE(e.no_sensors);
  EXPECT_EQ(e.absent, 0xFF);
  MagneticSamples out{};
  EXPECT_TRUE(sensors.trigger().no_sensors);
  EXPECT_TRUE(sensors.read(out).no_sensors);
}

TEST_F(Ist8308Test, TriggerThenReadGivesEverySensorsOwnFieldInCounts) {
  board.populate(0xFF);
  ASSERT_FALSE(sensors.init(ist::Range::k500uT).any());
  for (std::size_t b = 0; b < 8; ++b)
    board.sensors[b]->set_field_ut(10.0 * static_cast<double>(b) - 30.0, 45.5, -250.0 + static_cast<double>(b));
  ASSERT_FALSE(sensors.trigger().any());
  board.clock.advance_ms(sensors.conversion_ms());
  MagneticSamples out{};
  ASSERT_FALSE(sensors.read(out).any());
  for (std::size_t b = 0; b < 8; ++b) {
    EXPECT_EQ(out[b].x, static_cast<std::int16_t>(66 * (static_cast<int>(b) - 3))) << b;  // 6.6 LSB/uT
    EXPECT_EQ(out[b].y, 300) << b;                                                       // 45.5 * 6.6 = 300.3
    EXPECT_EQ(out[b].z, static_cast<std::int16_t>(std::lround((-250.0 + static_cast<double>(b)) * 6.6))) << b;
    EXPECT_EQ(board.sensors[b]->measurements(), 1u);
  }
}

static_assert(ist::osr_for_rate(200) == ist::Osr::k4);   // 333 Hz >= 1.25 * 200
static_assert(ist::osr_for_rate(160) == ist::Osr::k8);   // 200 Hz >= 1.25 * 160
static_assert(ist::osr_for_rate(100) == ist::Osr::k8);   // OSR 16 gives only 100 Hz < 125
static_assert(ist::osr_for_rate(80) == ist::Osr::k16);
static_assert(ist::osr_for_rate(40) == ist::Osr::k32);
static_assert(ist::osr_for_rate(1) == ist::Osr::k32);
static_assert(ist::conversion_ms(ist::Osr::k8) == 5 && ist::conversion_ms(ist::Osr::k4) == 4);

TEST_F(Ist8308Test, OversamplingIsWrittenAndVerified) {
  init_with(0x81);
  ASSERT_FALSE(sensors.set_osr(ist::Osr::k32).any());
  EXPECT_EQ(sensors.osr(), ist::Osr::k32);
  EXPECT_EQ(board.sensors[7]->reg(ist::reg::kOsrCntl), 0x2D);
  board.sensors[0]->set_ignore_writes_to(ist::reg::kOsrCntl);
  const hw::MagnetometerErrors e = sensors.set_osr(ist::Osr::k2);
  EXPECT_EQ(e.verify_failed, 0x01);
  EXPECT_EQ(sensors.osr(), ist::Osr::k32) << "state follows the sensors, not the wish";
}

// What the application sees (hw::MagnetometerArray): physical settings, rounded to the part's.
static_assert(ist::osr_for_ratio(1) == ist::Osr::k1 && ist::osr_for_ratio(3) == ist::Osr::k2);
static_assert(ist::osr_for_ratio(32) == ist::Osr::k32 && ist::osr_for_ratio(255) == ist::Osr::k32);
static_assert(ist::range_for_full_scale_ut(200) == ist::Range::k200uT);
static_assert(ist::range_for_full_scale_ut(201) == ist::Range::k500uT);

TEST_F(Ist8308Test, InterfaceSettingsArePhysicalAndGoToTheRegisters) {
  init_with(0x05);
  hw::MagnetometerArray& array = sensors;
  EXPECT_EQ(array.settings().full_scale_ut, 500);
  EXPECT_EQ(array.settings().oversampling, 8);
  EXPECT_EQ(array.settings().filter_level, 0);
  ASSERT_FALSE(array.set_full_scale_ut(200).any());
  ASSERT_FALSE(array.set_oversampling(16).any());
  ASSERT_FALSE(array.set_filter_level(hw::kMaxFilterLevel).any());
  EXPECT_EQ(array.settings().full_scale_ut, 200);
  EXPECT_EQ(array.settings().oversampling, 16);
  EXPECT_EQ(array.settings().filter_level, 3);
  EXPECT_EQ(board.sensors[2]->reg(ist::reg::kCntl4), 0x01);
  EXPECT_EQ(board.sensors[2]->reg(ist::reg::kOsrCntl), ist::osr_register(ist::Osr::k16));
  EXPECT_EQ(board.sensors[2]->reg(ist::reg::kCntl1), ist::filter_register(ist::Filter::kHigh));
  EXPECT_EQ(array.conversion_ms(), 10u);
  ASSERT_FALSE(array.set_sample_rate_hz(200).any());  // 250 Sa/s with margin: OSR 4
  EXPECT_EQ(array.settings().oversampling, 4);
  EXPECT_EQ(array.init().all() & 0x05, 0) << "the unpopulated buses are absent";
  ASSERT_EQ(array.sensor_map(), 0x05);  // init keeps the settings:
  EXPECT_EQ(board.sensors[0]->reg(ist::reg::kCntl4), 0x01);
  EXPECT_EQ(board.sensors[0]->reg(ist::reg::kOsrCntl), ist::osr_register(ist::Osr::k4));
  board.sensors[0]->set_ignore_writes_to(ist::reg::kCntl4);
  EXPECT_EQ(array.set_full_scale_ut(500).verify_failed, 0x01);
  EXPECT_EQ(array.settings().full_scale_ut, 200) << "kept until every sensor took it";
}

TEST_F(Ist8308Test, RangeChangesSensitivity) {
  init_with(0x01);
  board.sensors[0]->set_field_ut(100.0, -100.0, 0.0);
  ASSERT_FALSE(sensors.set_range(ist::Range::k200uT).any());
  EXPECT_EQ(sensors.range(), ist::Range::k200uT);
  ASSERT_FALSE(sensors.trigger().any());
  board.clock.advance_ms(sensors.conversion_ms());
  MagneticSamples out{};
  ASSERT_FALSE(sensors.read(out).any());
  EXPECT_EQ(out[0].x, 1320);
  EXPECT_EQ(out[0].y, -1320);
}

TEST_F(Ist8308Test, ReadWithoutMeasurementIsNotReady) {
  init_with(0x03);
  MagneticSamples out{};
  EXPECT_EQ(sensors.read(out).not_ready, 0x03);
  ASSERT_FALSE(sensors.trigger().any());
  EXPECT_EQ(sensors.read(out).not_ready, 0x03) << "still converting";
  ASSERT_FALSE(sensors.trigger().any());
  board.clock.advance_ms(sensors.conversion_ms());
  EXPECT_FALSE(sensors.read(out).any());
  EXPECT_EQ(sensors.read(out).not_ready, 0x03) << "data are read once per measurement";
}

TEST_F(Ist8308Test, SensorThatDisappearsIsReportedPerBus) {
  board.populate(0xFF);
  ASSERT_FALSE(sensors.init(ist::Range::k500uT).any());
  board.sensors[5]->set_nak_data(true);
  const hw::MagnetometerErrors t = sensors.trigger();
  EXPECT_EQ(t.absent, 0x20);
  board.clock.advance_ms(sensors.conversion_ms());
  MagneticSamples out{};
  const hw::MagnetometerErrors r = sensors.read(out);
  EXPECT_EQ(r.absent, 0x20);
  EXPECT_EQ(r.not_ready, 0) << "the others were triggered and are ready";
  board.sensors[5]->set_nak_data(false);
  EXPECT_EQ(sensors.read(out).not_ready, 0xFF) << "nothing triggered since the last read";
}

TEST_F(Ist8308Test, SensorWhoseTriggerFailedIsNotReadyEvenWithOldUnreadData) {
  init_with(0x03);
  ASSERT_FALSE(sensors.trigger().any());  // both measure; bus 1's data stay unread below
  board.clock.advance_ms(sensors.conversion_ms());
  board.sensors[1]->set_nak_data(true);
  MagneticSamples out{};
  EXPECT_EQ(sensors.read(out).absent, 0x02);
  EXPECT_EQ(sensors.trigger().absent, 0x02);
  board.clock.advance_ms(sensors.conversion_ms());
  board.sensors[1]->set_nak_data(false);
  EXPECT_TRUE(board.sensors[1]->data_ready()) << "old data still flagged ready";
  const hw::MagnetometerErrors e = sensors.read(out);
  EXPECT_EQ(e.not_ready, 0x02);
  EXPECT_EQ(e.absent, 0);
}

TEST_F(Ist8308Test, HungSensorIsABusFault) {
  init_with(0x0F);
  board.sensors[2]->set_hold_sda(true);
  const hw::MagnetometerErrors e = sensors.trigger();
  EXPECT_EQ(e.bus_fault, 0x04);
  EXPECT_EQ(e.absent, 0);
}

}  // namespace
}  // namespace magtrack::fw
