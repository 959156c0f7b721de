// Power, calibration button and LED (paper Sections 6 and 8, "misc", once a second), over the board's
// control port. Started from the power button (no USB), the board closed its battery hold at power-up;
// once USB power is present the battery is released. In calibration mode (P0 held at power-up) the
// recording runs on battery with the LED flashing; a P0 press ends it early; kGraceSeconds after it
// ended the board releases the battery hold, which switches it off, unless USB power has arrived.
#pragma once

#include <cstdint>

#include "app/buttons.hpp"
#include "app/console.hpp"
#include "app/sampler.hpp"
#include "app/scheduler.hpp"
#include "hw/gpio_port.hpp"

namespace magtrack::fw::app {

// Where the control signals are on the control port.
struct ControlPins {
  hw::PinMask button_p0 = 0;     // active low
  hw::PinMask button_power = 0;  // active low
  hw::PinMask vbus_sense = 0;    // high: USB power present
  hw::PinMask battery_hold = 0;  // high: keep the battery connected
  hw::PinMask led = 0;           // high: on
};

// Power-up, the first thing the board does: closes the battery hold when there is no USB power (the
// power button started the board, and lets go of it soon) and returns cal_Flag (P0 held).
bool power_up(hw::GpioPort& control, const ControlPins& pins);

class PowerTask final : public Task {
 public:
  static constexpr std::uint32_t kGraceSeconds = 30;

  PowerTask(hw::GpioPort& control, const ControlPins& pins, Buttons& buttons, Sampler& sampler, Console& console)
      : control_(control), pins_(pins), buttons_(buttons), sampler_(sampler), console_(console) {}

  // cal_Flag, from power_up().
  void set_calibration(bool calibration) { calibration_ = calibration; }
  void run(std::uint32_t now_ms) override;

  bool calibration() const { return calibration_; }
  // Seconds since the calibration recording ended (0 while it runs, or outside calibration mode).
  std::uint32_t idle_seconds() const { return idle_seconds_; }

 private:
  hw::GpioPort& control_;
  ControlPins pins_;
  Buttons& buttons_;
  Sampler& sampler_;
  Console& console_;
  bool calibration_ = false;
  std::uint32_t idle_seconds_ = 0;
  bool led_ = false;
};

}  // namespace magtrack::fw::app
