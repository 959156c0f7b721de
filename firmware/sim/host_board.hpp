// The whole firmware application on the simulated board: the real parallel I2C engine, IST8308
// driver, sampler, console and scheduler, on a simulated GPIO port with simulated IST8308s and a
// simulated 24M01, wired like board/stm32f405/main.cpp does it. Drive it with step(now_ms); talk to
// it through the ByteTransport given. What the sensors measure comes from a SensorFeed.
#pragma once

#include <cstdint>
#include <memory>

#include "app/cal_recorder.hpp"
#include "app/console.hpp"
#include "app/sampler.hpp"
#include "app/scheduler.hpp"
#include "drivers/eeprom_24m01.hpp"
#include "drivers/ist8308.hpp"
#include "sim/sim_eeprom.hpp"
#include "sim/sim_sensor_board.hpp"

namespace magtrack::fw::sim {

// Sets what every populated simulated sensor will measure at `now_ms` (set_field_ut or set_raw_counts).
class SensorFeed {
 public:
  virtual ~SensorFeed() = default;
  virtual void update(std::uint32_t now_ms, drivers::ist8308::Range range, SimSensorBoard& board) = 0;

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

 private:
  hw::Clock& clock_;
  bool present_ = false;
  double start_c_ = 0.0, ramp_c_per_s_ = 0.0;
};

class HostBoard {
 public:
  HostBoard(hw::ByteTransport& io, hw::BusMask populated, SensorFeed& feed);
  HostBoard(const HostBoard&) = delete;
  HostBoard& operator=(const HostBoard&) = delete;

  // Advances the board to now_ms (never backwards) a millisecond at a time, running the tasks due.
  void step(std::uint32_t now_ms);

  SimSensorBoard& board() { return board_; }
  drivers::Ist8308Array& sensors() { return sensors_; }
  app::Sampler& sampler() { return sampler_; }
  app::Console& console() { return console_; }
  SimEeprom& eeprom_chip() { return eeprom_chip_; }
  SimThermometer& thermometer() { return thermometer_; }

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
  app::Sampler sampler_;
  app::SamplerTask sampler_task_;
  app::Scheduler scheduler_;
  app::Scheduler::TaskId sensor_task_;
  SimThermometer thermometer_;
  app::Console console_;
};

}  // namespace magtrack::fw::sim
