// The board's control port, simulated: buttons P0 and power, USB power sense (VBUS), battery hold and
// LED on port A's pins as on the real board (board/stm32f405/pinout.hpp). No heap: the QEMU image, whose
// GPIO QEMU does not emulate, uses it too.
#pragma once

#include "app/power_task.hpp"
#include "hw/gpio_port.hpp"

namespace magtrack::fw::sim {

// Inputs the simulation sets (buttons, VBUS), outputs the firmware drives (battery hold, LED).
class SimControlPort final : public hw::GpioPort {
 public:
  static constexpr app::ControlPins kPins{1u << 0, 1u << 1, 1u << 9, 1u << 4, 1u << 5};

  hw::PinMask read() override {
    hw::PinMask v = latch_;
    v = static_cast<hw::PinMask>(p0_down ? v & ~kPins.button_p0 : v | kPins.button_p0);
    v = static_cast<hw::PinMask>(power_down ? v & ~kPins.button_power : v | kPins.button_power);
    v = static_cast<hw::PinMask>(usb_power ? v | kPins.vbus_sense : v & ~kPins.vbus_sense);
    return v;
  }
  void set_reset(hw::PinMask set, hw::PinMask reset) override {
    const bool was_on = led_on();
    latch_ = static_cast<hw::PinMask>((latch_ & ~reset) | set);  // a pin in both masks is set, as on the STM32
    if (!was_on && led_on()) ++led_flashes_;
  }

  bool led_on() const { return (latch_ & kPins.led) != 0; }
  bool battery_held() const { return (latch_ & kPins.battery_hold) != 0; }
  unsigned led_flashes() const { return led_flashes_; }  // off -> on transitions

  bool p0_down = false;
  bool power_down = false;  // the power button (released: pulled up)
  bool usb_power = true;

 private:
  hw::PinMask latch_ = 0;  // outputs start low: LED off, battery hold open
  unsigned led_flashes_ = 0;
};

}  // namespace magtrack::fw::sim
