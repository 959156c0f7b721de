// Firmware entry (paper Figure 3): MCU init, sensor map and sensor init, then the application
// (app/application.hpp: the same tasks as the simulated board) on the cooperative scheduler forever.
#include "app/application.hpp"
#include "app/cal_recorder.hpp"
#include "board/stm32f405/adc.hpp"
#include "board/stm32f405/board_tasks.hpp"
#include "board/stm32f405/bootloader.hpp"
#include "board/stm32f405/faults.hpp"
#include "board/stm32f405/main_loop.hpp"
#include "board/stm32f405/otg_fs_device.hpp"
#include "board/stm32f405/pinout.hpp"
#include "board/stm32f405/stm32_gpio_port.hpp"
#include "board/stm32f405/stm32_parallel_i2c.hpp"
#include "board/stm32f405/system_clock.hpp"
#include "board/stm32f405/systick_clock.hpp"
#include "board/stm32f405/usart_transport.hpp"
#include "drivers/eeprom_24m01.hpp"
#include "drivers/ist8308.hpp"
#include "drivers/parallel_i2c.hpp"
#include "drivers/usb_cdc_acm.hpp"
#include "util/transport_switch.hpp"

namespace {
using namespace magtrack::fw;
using board::Links;

constexpr app::ControlPins kControlPins{board::kButtonP0, board::kButtonPower, board::kVbusSense,
                                        board::kBatteryHold, board::kLed};

}  // namespace

extern "C" [[noreturn]] void magtrack_main() {
  // ---- MCU init
  const stm32::SystemClock clk = stm32::init_system_clock();
  static const stm32::BootReport boot = stm32::read_boot_report();
  stm32::enable_fault_handlers();
  (void)stm32::ensure_brownout_level3();  // best effort: the default (BOR off) still boots
  static stm32::SysTickClock clock(clk.core_hz);
  stm32::enable_gpio_clocks(0x7);  // GPIOA, GPIOB, GPIOC

  static stm32::Stm32GpioPort control(board::kControlPort);
  control.make_push_pull_outputs(board::kLed | board::kBatteryHold);
  control.make_inputs_pull_up(board::kButtonP0 | board::kButtonPower);
  clock.delay_us(20);  // let the pull-ups charge the button lines
  const bool calibration = app::power_up(control, kControlPins);  // battery hold, cal_Flag (P0 held)

  static stm32::Stm32GpioPort port_b(stm32::gpio::kPortB);
  port_b.make_alternate(board::kUsartPins, board::kUsartAf);
  port_b.make_open_drain_outputs(board::kEepromSclPin | board::kEepromSdaPin);
  static stm32::UsartTransport uart(clk.apb2_hz, 115200);
  // USB needs the crystal: the HSI-based 48 MHz is outside the USB tolerance.
  static stm32::OtgFsDevice usb;
  const bool usb_up = clk.source == stm32::ClockSource::kPllFromHse && usb.init();
  // (The unique-ID area is only read when USB is up: it is not mapped under QEMU.)
  static drivers::UsbCdcAcm cdc(usb, usb_up ? stm32::unique_id_string() : "0");
  usb.attach(cdc);
  static util::TransportSwitch io(cdc, uart);
  static Links links(uart, usb, cdc, usb_up, control, board::kVbusSense);

  static stm32::Stm32GpioPort sensor_port(board::kSensorPort);
  sensor_port.make_open_drain_outputs(board::kSensorSdaPins | board::kSensorSclPin);
  // Fast-mode bit timing on the cycle counter (see pinout.hpp).
  static stm32::CycleDelay sensor_bit_waits(clock, board::kI2cLowNs, board::kI2cHighNs);
  static const drivers::ParallelI2cConfig sensor_bus_cfg = board::sensor_bus_config();
  static stm32::Stm32ParallelI2c sensor_buses(sensor_port, sensor_bit_waits, sensor_bus_cfg);
  sensor_buses.release_all();

  static stm32::CycleDelay eeprom_bit_waits(clock, board::kI2cLowNs, board::kI2cHighNs);
  static const drivers::ParallelI2cConfig eeprom_bus_cfg = board::eeprom_bus_config();
  static stm32::Stm32ParallelI2c eeprom_bus(port_b, eeprom_bit_waits, eeprom_bus_cfg);
  eeprom_bus.release_all();
  static const drivers::Eeprom24m01Config eeprom_cfg{};
  static drivers::Eeprom24m01 eeprom(eeprom_bus, clock, eeprom_cfg);
  static app::CalRecorder recorder(eeprom);

  static stm32::Adc1 adc;
  static stm32::AdcThermometer adc_thermometer(adc);
  control.make_analog(board::kSupplySense);
  static stm32::AdcVoltage supply(adc, board::kSupplyAdcChannel, board::kSupplyDividerTop, board::kSupplyDividerBottom);

  // ---- Sensor map and sensor init
  static const drivers::Ist8308Config sensor_cfg{};
  static drivers::Ist8308Array sensors(sensor_buses, clock, sensor_cfg);
  const hw::MagnetometerErrors init_errors = sensors.init(drivers::ist8308::Range::k500uT);

  // ---- The application
  app::BoardParts parts{io, clock, sensors, control, kControlPins, "stm32f405", &adc_thermometer, &recorder, &supply,
                        &links};
  parts.reset_cause = app::reset_cause_name(boot.cause);
  parts.last_fault = &boot.fault;
  parts.inject_fault = &stm32::inject_usage_fault;
  parts.enter_bootloader = &stm32::enter_system_bootloader;
  static app::Application application(parts);
  application.start(calibration, init_errors.no_sensors);
  stm32::run_application(application, clock, links);
}
