// Debounced buttons (paper Section 8, "Read buttons", every 5 ms): a pin changes state only after
// `samples` consecutive reads agree, and presses are latched until taken. The first sample is taken as
// the buttons' state, not as a change: a button held at power-up (P0, the calibration request) is not
// a press; it has to be released and pressed again to count.
#pragma once

#include <cstdint>

#include "hw/gpio_port.hpp"

namespace magtrack::fw::app {

class Buttons {
 public:
  Buttons(hw::GpioPort& port, hw::PinMask pins, bool active_low, std::uint8_t samples = 4)
      : port_(port), pins_(pins), active_low_(active_low), samples_(samples == 0 ? 1 : samples) {}

  void sample();                       // one read of the port
  hw::PinMask pressed() const { return stable_; }
  hw::PinMask take_presses();          // buttons that went down since the last call

 private:
  hw::GpioPort& port_;
  hw::PinMask pins_;
  bool active_low_;
  std::uint8_t samples_;
  bool started_ = false;
  hw::PinMask stable_ = 0;
  hw::PinMask presses_ = 0;
  std::uint8_t count_[16] = {};
};

}  // namespace magtrack::fw::app
