#include "app/power_task.hpp"

namespace magtrack::fw::app {

bool power_up(hw::GpioPort& control, const ControlPins& pins) {
  const hw::PinMask at_power_up = control.read();
  if ((at_power_up & pins.vbus_sense) == 0) control.set_reset(pins.battery_hold, 0);
  return (at_power_up & pins.button_p0) == 0;
}

void PowerTask::run(std::uint32_t now_ms) {
  const bool usb = (control_.read() & pins_.vbus_sense) != 0;
  if (usb) control_.set_reset(0, pins_.battery_hold);  // on USB power: the battery is not needed
  const bool p0 = (buttons_.take_presses() & pins_.button_p0) != 0;
  if (calibration_ && sampler_.recording() && p0) console_.stop_streaming(now_ms);
  if (calibration_ && !sampler_.recording()) {
    if (idle_seconds_ < kGraceSeconds) ++idle_seconds_;
    if (idle_seconds_ >= kGraceSeconds && !usb) control_.set_reset(0, pins_.battery_hold);  // off
  }
  led_ = !led_;
  control_.set_reset(led_ ? pins_.led : 0, led_ ? 0 : pins_.led);
}

}  // namespace magtrack::fw::app
