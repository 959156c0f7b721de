#include "app/power_task.hpp"

namespace magtrack::fw::app {

bool power_up(hw::GpioPort& control, const ControlPins& pins) {
  const hw::PinMask at_power_up = control.read();
  if ((at_power_up & pins.vbus_sense) == 0) control.set_reset(pins.battery_hold, 0);
  return (at_power_up & pins.button_p0) == 0;
}

void PowerTask::run(std::uint32_t now_ms) {
  if (off_ != PowerOff::kNone) return;  // waiting for the supply to go
  const bool usb = (control_.read() & pins_.vbus_sense) != 0;
  if (usb) control_.set_reset(0, pins_.battery_hold);  // on USB power: the battery is not needed
  const hw::PinMask presses = buttons_.take_presses();
  const bool low = battery_low();  // read every run, so the count of low readings is consecutive
  if (!usb && (presses & pins_.button_power) != 0) return switch_off(PowerOff::kPowerButton, now_ms);
  if (!usb && low) return switch_off(PowerOff::kLowBattery, now_ms);
  if (idle_too_long(usb)) return switch_off(PowerOff::kIdle, now_ms);
  if (calibration_ && sampler_.recording() && (presses & pins_.button_p0) != 0) console_.stop_streaming(now_ms);
  if (calibration_ && !sampler_.recording()) {
    if (idle_seconds_ < kGraceSeconds) ++idle_seconds_;
    if (idle_seconds_ >= kGraceSeconds && !usb) return switch_off(PowerOff::kCalibrationDone, now_ms);
  }
  show_state();
}

bool PowerTask::battery_low() {
  std::uint32_t mv = 0;
  if (supply_ == nullptr || !supply_->read_millivolts(mv) || mv >= kLowBatteryMv) {
    low_readings_ = 0;
    return false;
  }
  if (low_readings_ < kLowBatteryChecks) ++low_readings_;
  return low_readings_ >= kLowBatteryChecks;
}

bool PowerTask::idle_too_long(bool usb) {
  const std::uint32_t commands = console_.commands();
  const bool active = usb || calibration_ || sampler_.running() || commands != commands_seen_;
  commands_seen_ = commands;
  unused_seconds_ = active ? 0 : unused_seconds_ + 1;
  return unused_seconds_ >= kIdleOffSeconds;
}

void PowerTask::switch_off(PowerOff why, std::uint32_t now_ms) {
  console_.stop_streaming(now_ms);
  off_ = why;
  control_.set_reset(0, static_cast<hw::PinMask>(pins_.led | pins_.battery_hold));  // on battery: off
}

// The LED: flashing (toggled once a second) while a recording runs, steadily on otherwise.
void PowerTask::show_state() {
  led_ = sampler_.recording() ? !led_ : true;
  control_.set_reset(led_ ? pins_.led : 0, led_ ? 0 : pins_.led);
}

}  // namespace magtrack::fw::app
