// The whole firmware application on the simulated board: app::Application (the same tasks as
// board/stm32f405/main.cpp runs: sampler, console, buttons, power/LED/P0, temperature, scheduler) with
// the real parallel I2C engine and IST8308 driver, on a simulated GPIO port with simulated IST8308s, a
// simulated 24M01 and a simulated control port (buttons, USB power sense, battery hold, LED). Drive it
// with step(now_ms); talk to it through the ByteTransport given. What the sensors measure comes from a
// SensorFeed.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "app/application.hpp"
#include "app/cal_recorder.hpp"
#include "app/console.hpp"
#include "app/sampler.hpp"
#include "drivers/eeprom_24m01.hpp"
#include "drivers/ist8308.hpp"
#include "sim/models/sim_control_port.hpp"
#include "sim/host/sim_eeprom.hpp"
#include "sim/host/sim_sensor_board.hpp"

namespace magtrack::fw::sim {

// Sets what every populated simulated sensor will measure at `now_ms` (set_field_ut or set_raw_counts).
class SensorFeed {
 public:
  virtual ~SensorFeed() = default;
  virtual void update(std::uint32_t now_ms, drivers::ist8308::Range range, SimSensorBoard& board) = 0;
  // The board's temperature, degC, before each update (only while the board has a thermometer): a feed
  // whose sensors drift with it follows it (LibraryFeed); others ignore it.
  virtual void set_temperature_c(double /*temperature_c*/) {}

 protected:
  SensorFeed() = default;
  SensorFeed(const SensorFeed&) = default;
  SensorFeed& operator=(const SensorFeed&) = default;
};

// A laboratory background (0, 20, -42 uT, as libmagtrack's default) plus a slow 5 uT rotation in the
// x-y plane (period 10 s), sensor b seeing it phase-shifted by b * 45 degrees.
class RotatingFieldFeed final : public SensorFeed {
 public:
  void update(std::uint32_t now_ms, drivers::ist8308::Range range, SimSensorBoard& board) override;
};

// The board's thermometer: absent (no reading, "err no temperature") until set(); then start_c plus
// ramp_c_per_s times the board clock's seconds, in 0.1 degC like the STM32's sensor reports it.
class SimThermometer final : public hw::Thermometer {
 public:
  explicit SimThermometer(hw::Clock& clock) : clock_(clock) {}
  void set(double start_c, double ramp_c_per_s) {
    present_ = true;
    start_c_ = start_c;
    ramp_c_per_s_ = ramp_c_per_s;
  }
  bool read_decicelsius(std::int32_t& t) override;
  bool present() const { return present_; }
  double celsius() const;  // what the thermometer shows now (unrounded)

 private:
  hw::Clock& clock_;
  bool present_ = false;
  double start_c_ = 0.0, ramp_c_per_s_ = 0.0;
};

// The board's supply measurement: absent ("err no supply measurement") until set(), then what was set.
class SimSupply final : public hw::VoltageSensor {
 public:
  void set(std::uint32_t millivolts) {
    present_ = true;
    mv_ = millivolts;
  }
  bool read_millivolts(std::uint32_t& mv) override {
    mv = mv_;
    return present_;
  }

 private:
  bool present_ = false;
  std::uint32_t mv_ = 0;
};

struct HostBoardOptions {
  bool usb_power = true;  // VBUS present: powered by the host, never switches itself off
  bool hold_p0 = false;   // P0 held at power-up: the calibration recording (paper Section 6)
  std::uint32_t p0_release_ms = 1000;  // when the held P0 is let go (board time)
  // A thermometer from power-up (SimThermometer::set), so a boot-time recording's header has it too.
  bool thermometer = false;
  double temperature_c = 0.0, temperature_ramp_c_per_s = 0.0;
  // The EEPROM's contents at power-up (SimEeprom::kSize bytes); empty: an erased chip.
  std::vector<std::uint8_t> eeprom_image;
};

class HostBoard {
 public:
  HostBoard(hw::ByteTransport& io, hw::BusMask populated, SensorFeed& feed, const HostBoardOptions& options = {});
  HostBoard(const HostBoard&) = delete;
  HostBoard& operator=(const HostBoard&) = delete;

  // Advances the board to now_ms (never backwards) a millisecond at a time, running the tasks due.
  void step(std::uint32_t now_ms);

  SimSensorBoard& board() { return board_; }
  drivers::Ist8308Array& sensors() { return sensors_; }
  app::Sampler& sampler() { return app_.sampler(); }
  app::Console& console() { return app_.console(); }
  SimEeprom& eeprom_chip() { return eeprom_chip_; }
  SimThermometer& thermometer() { return thermometer_; }
  SimSupply& supply() { return supply_; }
  SimControlPort& control() { return control_; }
  app::Application& application() { return app_; }
  // The board switched itself off: battery hold released with no USB power (the real board loses its
  // supply there; the simulated one stops running its tasks).
  bool powered_off() const { return !control_.battery_held() && !control_.usb_power; }

 private:
  static drivers::ParallelI2cConfig eeprom_bus_config();

  SensorFeed& feed_;
  SimSensorBoard board_;
  drivers::Ist8308Config sensor_config_{};
  drivers::Ist8308Array sensors_;
  SimGpioPort eeprom_port_;
  SimEeprom eeprom_chip_;
  const drivers::ParallelI2cConfig eeprom_bus_cfg_ = eeprom_bus_config();
  drivers::ParallelI2c eeprom_bus_;
  drivers::Eeprom24m01Config eeprom_config_{};
  drivers::Eeprom24m01 eeprom_;
  app::CalRecorder recorder_;
  SimThermometer thermometer_;
  SimSupply supply_;
  SimControlPort control_;
  HostBoardOptions options_;
  bool p0_held_from_power_up_ = false;
  app::Application app_;
};

}  // namespace magtrack::fw::sim
