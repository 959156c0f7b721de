#include "app/application.hpp"

namespace magtrack::fw::app {

Application::Application(const BoardParts& parts)
    : parts_(parts),
      sampler_(parts_.sensors, parts_.io),
      scheduler_(&parts_.clock),  // timed: the worst task run in `status`
      buttons_(parts_.control, static_cast<hw::PinMask>(parts_.pins.button_p0 | parts_.pins.button_power),
               /*active_low=*/true),
      buttons_task_(buttons_),
      sensor_task_(sampler_),
      sensor_id_(add_early_tasks()),
      temperature_(parts_.thermometer != nullptr ? *parts_.thermometer : no_thermometer_),
      console_(ConsoleContext{parts_.io, parts_.clock, parts_.sensors, sampler_, scheduler_, sensor_id_,
                              parts_.board_name, console_thermometer(), parts_.recorder, parts_.supply,
                              parts_.reset_cause, parts_.last_fault, parts_.inject_fault,
                              parts_.enter_bootloader, parts_.links}),
      console_task_(parts_.links, console_),
      power_(parts_.control, parts_.pins, buttons_, sampler_, console_, parts_.supply) {
  const std::uint32_t now = parts_.clock.now_ms();
  scheduler_.add(console_task_, Period::every_ms(10), now);
  scheduler_.add(power_, Period::every_ms(1000), now);
  scheduler_.add(temperature_, Period::every_ms(100), now);
}

// The buttons and the sensor task go first, as on the paper's Figure 3; the console needs the sensor
// task's id, so these two are registered while the members are still being built.
Scheduler::TaskId Application::add_early_tasks() {
  const std::uint32_t now = parts_.clock.now_ms();
  scheduler_.add(buttons_task_, Period::every_ms(5), now);
  return scheduler_.add(sensor_task_, Period::per_second(Console::kDefaultRate), now, /*enabled=*/false);
}

void Application::ConsoleTask::run(std::uint32_t now_ms) {
  if (links_ != nullptr) links_->poll();
  console_.poll(now_ms);
  if (links_ != nullptr) links_->poll();
}

void Application::write_text(const char* s) {
  std::size_t n = 0;
  while (s[n] != '\0') ++n;
  parts_.io.write(reinterpret_cast<const std::uint8_t*>(s), n);
}

void Application::start(bool calibration, bool no_sensors, bool greet) {
  power_.set_calibration(calibration);
  const std::uint32_t now = parts_.clock.now_ms();
  temperature_.run(now);  // a reading from the start (and the calibration's, into the recording's header)
  if (greet) {
    write_text("magtrack-fw " MAGTRACK_FW_VERSION " ready\r\n");
    if (no_sensors) write_text("warning: no sensors found\r\n");
  }
  if (calibration) {
    console_.set_rate(kCalRate, now);
    // Silent (no host asked for it): `cal` and `status` show the recording, or why there is none.
    (void)console_.start_recording(now);
  }
}

}  // namespace magtrack::fw::app
