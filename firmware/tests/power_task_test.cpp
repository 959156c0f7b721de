// The power / LED / P0 state machine (app/power_task, paper Sections 6 and 8) as the board runs it:
// the whole application on the simulated board (sim/host/host_board), its control port watched from outside.
#include "app/power_task.hpp"

#include <gtest/gtest.h>

#include <string>

#include "magtrack/cal_image.hpp"
#include "sim/host/host_board.hpp"
#include "util/ring_buffer.hpp"

namespace magtrack::fw {
namespace {

constexpr std::uint32_t kFullRecordingMs = 2000 * 100;  // 2000 records at Cal_rate = 10 Sa/s

class PowerTest : public ::testing::Test {
 protected:
  std::unique_ptr<sim::HostBoard> boot(bool hold_p0, bool usb_power) {
    sim::HostBoardOptions o;
    o.hold_p0 = hold_p0;
    o.usb_power = usb_power;
    auto b = std::make_unique<sim::HostBoard>(io, 0x0F, feed, o);
    drain();
    return b;
  }
  // Runs the board to `until_ms` (or until it is off); returns the time it stopped at.
  std::uint32_t run_until(sim::HostBoard& b, std::uint32_t until_ms) {
    while (now < until_ms && !b.powered_off()) {
      b.step(++now);
      drain();
    }
    return now;
  }
  void drain() {
    std::uint8_t buf[512];
    while (std::size_t n = io.host_receive(buf, sizeof buf)) out.append(reinterpret_cast<char*>(buf), n);
  }
  std::string command(sim::HostBoard& b, const std::string& line) {
    out.clear();
    io.host_send(reinterpret_cast<const std::uint8_t*>(line.data()), line.size());
    run_until(b, now + 30);
    return out;
  }

  util::RingTransport<8192, 256> io;
  sim::RotatingFieldFeed feed;
  std::uint32_t now = 0;
  std::string out;
};

// The paper's battery-mode calibration: P0 held at power-up, no USB. The board records a full
// acquisition at Cal_rate by itself, flashing its LED, then 30 s later switches itself off.
TEST_F(PowerTest, HeldP0OnBatteryRecordsAFullAcquisitionThenSwitchesOff) {
  auto b = boot(/*hold_p0=*/true, /*usb_power=*/false);
  EXPECT_TRUE(b->application().calibration_mode());
  EXPECT_TRUE(b->control().battery_held()) << "started from the power button: the battery hold closes at once";
  EXPECT_TRUE(b->sampler().recording()) << "the boot-time recording runs";
  EXPECT_EQ(out.find("ok record"), std::string::npos) << "silently: no host asked for it (" << out << ")";
  // P0 is let go at 1 s (HostBoardOptions::p0_release_ms): that is no press, the recording goes on.
  run_until(*b, kFullRecordingMs - 1000);
  EXPECT_TRUE(b->sampler().recording()) << "still recording at " << now << " ms";
  const std::uint32_t flashes = b->control().led_flashes();
  EXPECT_GE(flashes, (kFullRecordingMs - 1000) / 2000 - 1) << "the LED flashes (toggles once a second)";
  run_until(*b, kFullRecordingMs + 2000);
  EXPECT_FALSE(b->sampler().recording()) << "full";
  EXPECT_TRUE(b->control().battery_held()) << "holds on for the grace period";
  const std::uint32_t off = run_until(*b, kFullRecordingMs + 60'000);
  ASSERT_TRUE(b->powered_off());
  // Off between 30 and 32 s (the task's one-second granularity) after the recording ended.
  EXPECT_GE(off, kFullRecordingMs + app::PowerTask::kGraceSeconds * 1000);
  EXPECT_LE(off, kFullRecordingMs + (app::PowerTask::kGraceSeconds + 2) * 1000);
  // The EEPROM holds the whole recording, valid.
  const auto& mem = b->eeprom_chip().memory();
  cal_image::Header h;
  ASSERT_EQ(cal_image::check_image(mem.data(), mem.size(), h), cal_image::ImageStatus::kOk);
  EXPECT_EQ(h.count, 2000u);
  EXPECT_EQ(h.rate, 10u);
  EXPECT_EQ(h.k, 4u);
}

// USB power arriving keeps the board on after the recording (and releases the battery).
TEST_F(PowerTest, UsbPowerKeepsTheBoardOn) {
  auto b = boot(true, false);
  run_until(*b, 5000);
  b->control().usb_power = true;  // plugged in
  run_until(*b, 7000);
  EXPECT_FALSE(b->control().battery_held()) << "on USB power the battery is released";
  run_until(*b, kFullRecordingMs + 60'000);
  EXPECT_FALSE(b->powered_off());
  EXPECT_FALSE(b->sampler().recording());
}

// A P0 press (after the held one was let go) ends the recording early; what was recorded stays valid,
// and the board still switches off 30 s later on battery.
TEST_F(PowerTest, APressOfP0EndsTheRecordingEarly) {
  auto b = boot(true, false);
  run_until(*b, 10'000);
  b->control().p0_down = true;  // pressed
  run_until(*b, 10'100);
  b->control().p0_down = false;
  run_until(*b, 12'000);  // the power task (once a second) has seen it
  EXPECT_FALSE(b->sampler().recording());
  const auto& mem = b->eeprom_chip().memory();
  cal_image::Header h;
  ASSERT_EQ(cal_image::check_image(mem.data(), mem.size(), h), cal_image::ImageStatus::kOk);
  EXPECT_GE(h.count, 95u);  // about 10 s at 10 Sa/s
  EXPECT_LE(h.count, 111u);
  run_until(*b, 60'000);
  EXPECT_TRUE(b->powered_off());
}

// Without P0 there is no calibration mode: no recording by itself, and a board on battery stays on.
TEST_F(PowerTest, WithoutP0TheBoardNeitherRecordsNorSwitchesOff) {
  auto b = boot(false, false);
  EXPECT_FALSE(b->application().calibration_mode());
  EXPECT_TRUE(b->control().battery_held());
  run_until(*b, 60'000);
  EXPECT_FALSE(b->powered_off());
  EXPECT_FALSE(b->sampler().recording());
  EXPECT_EQ(command(*b, "cal\r\n"), "err no recording\r\n");
  // On USB power from the start the battery hold is never closed.
  now = 0;
  auto usb = boot(false, true);
  EXPECT_FALSE(usb->control().battery_held());
}

// A board switched on by its power button and left alone (no stream, no command) switches itself off
// after kIdleOffSeconds; a command restarts the count, and a stream keeps it on.
TEST_F(PowerTest, ABoardLeftIdleOnBatterySwitchesItselfOff) {
  constexpr std::uint32_t kIdleMs = app::PowerTask::kIdleOffSeconds * 1000;
  auto b = boot(false, false);
  run_until(*b, kIdleMs - 10'000);
  ASSERT_FALSE(b->powered_off());
  ASSERT_EQ(command(*b, "status\r\n").substr(0, 9), "ok status");
  const std::uint32_t last_command = now;
  const std::uint32_t off = run_until(*b, 3 * kIdleMs);
  ASSERT_TRUE(b->powered_off());
  EXPECT_EQ(b->application().power().power_off(), app::PowerOff::kIdle);
  EXPECT_GE(off, last_command + kIdleMs - 1000);
  EXPECT_LE(off, last_command + kIdleMs + 2000);
  EXPECT_FALSE(b->control().battery_held());

  now = 0;
  auto streaming = boot(false, false);
  ASSERT_EQ(command(*streaming, "rate 1\r\n").substr(0, 9), "ok rate 1");
  ASSERT_EQ(command(*streaming, "start\r\n").substr(0, 8), "ok start");
  run_until(*streaming, kIdleMs + 30'000);
  EXPECT_FALSE(streaming->powered_off()) << "streaming is not idle";
}

// A press of the power button (released after power-up) switches a board on battery off, cleanly:
// streaming stopped, the LED off, the battery hold released.
TEST_F(PowerTest, ThePowerButtonSwitchesABoardOnBatteryOff) {
  auto b = boot(/*hold_p0=*/false, /*usb_power=*/false);
  ASSERT_EQ(command(*b, "start\r\n").substr(0, 8), "ok start");
  run_until(*b, 3000);
  ASSERT_TRUE(b->sampler().running());
  b->control().power_down = true;
  run_until(*b, 3100);
  b->control().power_down = false;
  const std::uint32_t off = run_until(*b, 10'000);
  ASSERT_TRUE(b->powered_off());
  EXPECT_LE(off, 4200u) << "at the power task's next run after the press";
  EXPECT_EQ(b->application().power().power_off(), app::PowerOff::kPowerButton);
  EXPECT_FALSE(b->sampler().running());
  EXPECT_FALSE(b->control().led_on());
}

// Pressed during a battery-mode calibration, the recording is closed first: its image stays valid.
TEST_F(PowerTest, ThePowerButtonClosesARecordingBeforeSwitchingOff) {
  auto b = boot(true, false);
  run_until(*b, 8000);
  b->control().power_down = true;
  run_until(*b, 8100);
  b->control().power_down = false;
  run_until(*b, 12'000);
  ASSERT_TRUE(b->powered_off());
  const auto& mem = b->eeprom_chip().memory();
  cal_image::Header h;
  ASSERT_EQ(cal_image::check_image(mem.data(), mem.size(), h), cal_image::ImageStatus::kOk);
  EXPECT_GE(h.count, 75u);  // about 8 s at 10 Sa/s
  EXPECT_LE(h.count, 91u);
}

// On USB power the button cannot take the supply away: nothing happens.
TEST_F(PowerTest, ThePowerButtonDoesNothingOnUsbPower) {
  auto b = boot(false, true);
  ASSERT_EQ(command(*b, "start\r\n").substr(0, 8), "ok start");
  b->control().power_down = true;
  run_until(*b, 2000);
  b->control().power_down = false;
  run_until(*b, 5000);
  EXPECT_EQ(b->application().power().power_off(), app::PowerOff::kNone);
  EXPECT_TRUE(b->sampler().running());
}

// A low battery during a battery-mode calibration: after kLowBatteryChecks low readings in a row the
// recording is closed (valid image) and the board switches off; one low reading (a load dip) is not enough.
TEST_F(PowerTest, ALowBatteryClosesTheRecordingAndSwitchesOff) {
  auto b = boot(true, false);
  b->supply().set(3900);
  run_until(*b, 5000);
  b->supply().set(app::PowerTask::kLowBatteryMv - 100);  // a dip of one reading
  run_until(*b, 6000);
  b->supply().set(3900);
  run_until(*b, 10'000);
  EXPECT_FALSE(b->powered_off()) << "one low reading is no empty battery";
  EXPECT_TRUE(b->sampler().recording());
  b->supply().set(app::PowerTask::kLowBatteryMv - 1);
  const std::uint32_t off = run_until(*b, 20'000);
  ASSERT_TRUE(b->powered_off());
  EXPECT_GE(off, 10'000 + (app::PowerTask::kLowBatteryChecks - 1) * 1000);
  EXPECT_LE(off, 10'000 + (app::PowerTask::kLowBatteryChecks + 1) * 1000);
  EXPECT_EQ(b->application().power().power_off(), app::PowerOff::kLowBattery);
  const auto& mem = b->eeprom_chip().memory();
  cal_image::Header h;
  ASSERT_EQ(cal_image::check_image(mem.data(), mem.size(), h), cal_image::ImageStatus::kOk);
  EXPECT_GE(h.count, 100u);  // 10 to 13 s at 10 Sa/s
  EXPECT_LE(h.count, 135u);
}

// On USB power a low reading (no battery, or a weak port) switches nothing off.
TEST_F(PowerTest, ALowSupplyOnUsbPowerSwitchesNothingOff) {
  auto b = boot(false, true);
  b->supply().set(app::PowerTask::kLowBatteryMv - 500);
  run_until(*b, 10'000);
  EXPECT_EQ(b->application().power().power_off(), app::PowerOff::kNone);
}

// The LED shows acquisition: flashing while a recording runs, steadily on otherwise.
TEST_F(PowerTest, TheLedIsSteadyWithoutARecordingAndFlashesDuringOne) {
  auto b = boot(false, false);
  run_until(*b, 10'000);
  EXPECT_TRUE(b->control().led_on());
  EXPECT_EQ(b->control().led_flashes(), 1u) << "switched on once, never off";
  ASSERT_EQ(command(*b, "rate 10\r\n").substr(0, 10), "ok rate 10");
  ASSERT_EQ(command(*b, "record\r\n").substr(0, 9), "ok record");
  run_until(*b, 20'000);
  EXPECT_GE(b->control().led_flashes(), 5u) << "toggled once a second while recording";
}

}  // namespace
}  // namespace magtrack::fw
