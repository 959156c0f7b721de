// Power, calibration button and LED (paper Sections 6 and 8, "misc", once a second), over the board's
// control port. Started from the power button (no USB), the board closed its battery hold at power-up;
// once USB power is present the battery is released. In calibration mode (P0 held at power-up) the
// recording runs on battery with the LED flashing; a P0 press ends it early; kGraceSeconds after it
// ended the board releases the battery hold, which switches it off, unless USB power has arrived.
// On battery the board also switches itself off, cleanly (streaming stopped, a recording closed with
// its image valid), when the power button is pressed and when the measured supply stays below
// kLowBatteryMv for kLowBatteryChecks runs in a row, and when it is left idle (outside calibration
// mode, not streaming, no console command) for kIdleOffSeconds: a board switched on by mistake does
// not drain its battery. The LED flashes while a recording runs (the
// paper's "a flashing LED denotes acquisition") and is steadily on otherwise.
#pragma once

#include <cstdint>

#include "app/buttons.hpp"
#include "app/console.hpp"
#include "app/sampler.hpp"
#include "app/scheduler.hpp"
#include "hw/gpio_port.hpp"
#include "hw/voltage_sensor.hpp"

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

// Why the board switched itself off (kNone: it has not).
enum class PowerOff : std::uint8_t { kNone, kCalibrationDone, kPowerButton, kLowBattery, kIdle };

class PowerTask final : public Task {
 public:
  static constexpr std::uint32_t kGraceSeconds = 30;
  // The supply (battery, after the divider is undone) below which the board stops on battery. Assumed
  // for a single Li-ion cell near empty under load, where the 3.3 V regulator starts to drop out; the
  // board files do not say which battery is fitted, so a board with another one changes this.
  static constexpr std::uint32_t kLowBatteryMv = 3500;
  // Consecutive low readings (one a second) before acting: a load dip or one noisy conversion is no
  // empty battery.
  static constexpr std::uint32_t kLowBatteryChecks = 3;
  // On battery outside calibration mode: this long without streaming or a console command switches
  // the board off (the calibration mode has its own kGraceSeconds).
  static constexpr std::uint32_t kIdleOffSeconds = 600;

  // supply may be null (no measurement: no low-battery policy).
  PowerTask(hw::GpioPort& control, const ControlPins& pins, Buttons& buttons, Sampler& sampler, Console& console,
            hw::VoltageSensor* supply = nullptr)
      : control_(control), pins_(pins), buttons_(buttons), sampler_(sampler), console_(console), supply_(supply) {}

  // cal_Flag, from power_up().
  void set_calibration(bool calibration) { calibration_ = calibration; }
  void run(std::uint32_t now_ms) override;

  bool calibration() const { return calibration_; }
  // Seconds since the calibration recording ended (0 while it runs, or outside calibration mode).
  std::uint32_t idle_seconds() const { return idle_seconds_; }
  PowerOff power_off() const { return off_; }

 private:
  bool battery_low();
  // Counts the seconds on battery without activity (streaming, a command); true once they reach
  // kIdleOffSeconds.
  bool idle_too_long(bool usb);
  // Stops streaming (closing a recording: its image stays valid), the LED off, the battery released.
  void switch_off(PowerOff why, std::uint32_t now_ms);
  void show_state();

  hw::GpioPort& control_;
  ControlPins pins_;
  Buttons& buttons_;
  Sampler& sampler_;
  Console& console_;
  hw::VoltageSensor* supply_;
  bool calibration_ = false;
  std::uint32_t idle_seconds_ = 0;
  std::uint32_t low_readings_ = 0;
  std::uint32_t unused_seconds_ = 0;
  std::uint32_t commands_seen_ = 0;
  bool led_ = false;
  PowerOff off_ = PowerOff::kNone;
};

}  // namespace magtrack::fw::app
