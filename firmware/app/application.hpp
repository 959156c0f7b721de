// The firmware application (paper Figure 3), one assembly for every board: the real one
// (board/stm32f405/main.cpp) and the simulated one (sim/host/host_board) build their hardware and hand it
// here, so both run the same tasks in the same order: buttons 5 ms, sensors at the conversion rate,
// console 10 ms, power/LED/P0 1 s, temperature 100 ms.
#pragma once

#include <cstdint>

#include "app/buttons.hpp"
#include "app/cal_recorder.hpp"
#include "app/console.hpp"
#include "app/fault_record.hpp"
#include "app/link_poller.hpp"
#include "app/power_task.hpp"
#include "app/sampler.hpp"
#include "app/scheduler.hpp"
#include "app/temperature_task.hpp"
#include "hw/byte_transport.hpp"
#include "hw/clock.hpp"
#include "hw/gpio_port.hpp"
#include "hw/magnetometer_array.hpp"
#include "hw/thermometer.hpp"
#include "hw/voltage_sensor.hpp"

namespace magtrack::fw::app {

// What a board provides. Optional parts may be null.
struct BoardParts {
  hw::ByteTransport& io;
  hw::Clock& clock;
  hw::MagnetometerArray& sensors;  // initialised (the sensor map is known)
  hw::GpioPort& control;           // buttons, VBUS sense, battery hold, LED
  ControlPins pins;
  const char* board_name;
  hw::Thermometer* thermometer = nullptr;
  CalRecorder* recorder = nullptr;
  hw::VoltageSensor* supply = nullptr;
  LinkPoller* links = nullptr;
  const char* reset_cause = nullptr;        // why the MCU last reset (RCC_CSR), for `status`
  const FaultRecord* last_fault = nullptr;  // what the fault handler saved before that reset
  void (*inject_fault)() = nullptr;         // `fault` (debug): faults on purpose; does not return
  void (*enter_bootloader)() = nullptr;     // `dfu`: restarts into the ROM bootloader; does not return
};

class Application {
 public:
  static constexpr long kCalRate = 10;  // Cal_rate: 2000 records in 200 s

  // Registers the tasks (first runs one period after the clock's now); touches no pin yet.
  explicit Application(const BoardParts& parts);
  Application(const Application&) = delete;
  Application& operator=(const Application&) = delete;

  // After power_up() (power_task.hpp) gave cal_Flag: the banner ("warning: no sensors found" when none
  // answered) when `greet`, and, in calibration mode, the recording at Cal_rate.
  void start(bool calibration, bool no_sensors, bool greet = true);
  // The main loop's body: every task that is due.
  void run_due(std::uint32_t now_ms) { scheduler_.run_due(now_ms); }

  bool calibration_mode() const { return power_.calibration(); }
  Console& console() { return console_; }
  Sampler& sampler() { return sampler_; }
  Scheduler& scheduler() { return scheduler_; }
  const PowerTask& power() const { return power_; }

 private:
  class ButtonsTask final : public Task {
   public:
    explicit ButtonsTask(Buttons& b) : buttons_(b) {}
    void run(std::uint32_t) override { buttons_.sample(); }

   private:
    Buttons& buttons_;
  };
  class ConsoleTask final : public Task {
   public:
    ConsoleTask(LinkPoller* links, Console& console) : links_(links), console_(console) {}
    void run(std::uint32_t now_ms) override;

   private:
    LinkPoller* links_;
    Console& console_;
  };
  Scheduler::TaskId add_early_tasks();
  // Without a thermometer the console answers "err no temperature".
  hw::Thermometer* console_thermometer() { return parts_.thermometer != nullptr ? &temperature_ : nullptr; }
  void write_text(const char* s);

  class NoThermometer final : public hw::Thermometer {
   public:
    bool read_decicelsius(std::int32_t&) override { return false; }
  };

  BoardParts parts_;
  NoThermometer no_thermometer_;
  Sampler sampler_;
  Scheduler scheduler_;
  Buttons buttons_;
  ButtonsTask buttons_task_;
  SamplerTask sensor_task_;
  Scheduler::TaskId sensor_id_;
  TemperatureTask temperature_;
  Console console_;
  ConsoleTask console_task_;
  PowerTask power_;
};

}  // namespace magtrack::fw::app
