// The firmware for QEMU's netduinoplus2 (an STM32F405, emulated with its USART, timers and SysTick but
// not its GPIO, I2C or USB): the real application (app::Application: sampler, console, scheduler,
// power task, recorder), the real parallel I2C engine and IST8308 driver, the same startup, fault
// handlers, SysTick clock, USART1 console and main loop as board/stm32f405/main.cpp, with the hardware
// that QEMU lacks simulated inside the image:
//   - the sensor buses: a simulated open-drain port with eight simulated IST8308s (sensor k on bus k,
//     SDA PC0..PC7, SCL PC8 as on the board), each asking the paper's circle scene for its field at
//     every trigger: ideal sensors, so the host's nominal calibration fits their counts;
//   - the EEPROM: RAM holding exactly one full calibration recording (2000 records of 8 sensors);
//   - the control port: buttons released, USB power present (so the board never switches itself off);
//   - the millisecond clock: TIM2, read rather than counted by interrupts (timer_clock.hpp).
// USART1 is the only link. See firmware/README.md, "The real image under QEMU".
#include <cstdint>

#include "app/application.hpp"
#include "app/cal_recorder.hpp"
#include "board/qemu_netduinoplus2/timer_clock.hpp"
#include "board/stm32f405/faults.hpp"
#include "board/stm32f405/main_loop.hpp"
#include "board/stm32f405/pinout.hpp"
#include "board/stm32f405/stm32_gpio_port.hpp"
#include "board/stm32f405/system_clock.hpp"
#include "board/stm32f405/usart_transport.hpp"
#include "drivers/ist8308.hpp"
#include "drivers/parallel_i2c.hpp"
#include "magtrack/cal_image.hpp"
#include "sim/models/memory_eeprom.hpp"
#include "sim/models/paper_circle_scene.hpp"
#include "sim/models/sim_control_port.hpp"
#include "sim/models/sim_gpio_port.hpp"
#include "sim/models/sim_ist8308.hpp"

namespace {
using namespace magtrack::fw;

constexpr unsigned kSensorSclPin = 8;  // board::kSensorSclPin, as a pin number
static_assert(board::kSensorSclPin == 1u << kSensorSclPin);

// One full calibration recording of the eight sensors, as the 24M01 holds it.
constexpr auto kEepromBytes = static_cast<std::uint32_t>(
    magtrack::cal_image::image_bytes(sim::PaperCircleScene::kSensors, magtrack::cal_image::kMaxRecords));

class UartLink final : public app::LinkPoller {
 public:
  explicit UartLink(stm32::UsartTransport& uart) : uart_(uart) {}
  void poll() override { uart_.poll(); }

 private:
  stm32::UsartTransport& uart_;
};

// The simulated sensor side: eight IST8308 models on the simulated port, timed by the board's clock,
// measuring the paper's circle scene.
hw::I2cBuses& simulated_sensor_buses(hw::Clock& clock) {
  static sim::PaperCircleScene scene;
  static sim::SimIst8308 sensors[sim::PaperCircleScene::kSensors];
  static sim::SimGpioPort port;
  for (unsigned b = 0; b < sim::PaperCircleScene::kSensors; ++b) {
    sensors[b].set_clock(&clock);
    sensors[b].set_field_source(&scene, b);
    (void)port.attach(sensors[b], kSensorSclPin, b);  // 8 of the port's 16
  }
  static sim::NoDelay waits;  // the models are event driven: no bit time to wait for
  static const drivers::ParallelI2cConfig config = board::sensor_bus_config();
  static drivers::ParallelI2c buses(port, waits, config);
  buses.release_all();
  return buses;
}

}  // namespace

extern "C" [[noreturn]] void magtrack_main() {
  // ---- MCU init, as on the board
  const stm32::SystemClock clk = stm32::init_system_clock();
  static const stm32::BootReport boot = stm32::read_boot_report();
  stm32::enable_fault_handlers();
  static qemu::TimerClock clock;  // not SysTick: see timer_clock.hpp
  stm32::enable_gpio_clocks(0x2);  // GPIOB: the USART pins
  static stm32::Stm32GpioPort port_b(stm32::gpio::kPortB);
  port_b.make_alternate(board::kUsartPins, board::kUsartAf);
  static stm32::UsartTransport uart(clk.apb2_hz, 115200);  // QEMU's USART ignores the baud rate
  static UartLink links(uart);

  // ---- The simulated hardware
  static sim::SimControlPort control;  // buttons released, USB power present
  static std::uint8_t eeprom_storage[kEepromBytes];
  static sim::MemoryEeprom eeprom(eeprom_storage, kEepromBytes);
  static app::CalRecorder recorder(eeprom);
  hw::I2cBuses& sensor_buses = simulated_sensor_buses(clock);

  // ---- Sensor map and sensor init: the real driver on the simulated buses
  static const drivers::Ist8308Config sensor_cfg{};
  static drivers::Ist8308Array sensors(sensor_buses, clock, sensor_cfg);
  const hw::MagnetometerErrors init_errors = sensors.init(drivers::ist8308::Range::k500uT);
  const bool calibration = app::power_up(control, sim::SimControlPort::kPins);  // P0 is not held: false

  // ---- The application, as on the board
  app::BoardParts parts{uart, clock, sensors, control, sim::SimControlPort::kPins, "qemu-netduinoplus2",
                        /*thermometer=*/nullptr, &recorder, /*supply=*/nullptr, &links};
  parts.reset_cause = app::reset_cause_name(boot.cause);
  parts.last_fault = &boot.fault;
  parts.inject_fault = &stm32::inject_usage_fault;
  static app::Application application(parts);
  application.start(calibration, init_errors.no_sensors);
  stm32::run_application(application, clock, links);
}
