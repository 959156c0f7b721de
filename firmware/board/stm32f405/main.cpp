// Firmware entry: clock, pins, drivers, then the cooperative scheduler forever.
#include "board/stm32f405/pinout.hpp"
#include "board/stm32f405/stm32_gpio_port.hpp"
#include "board/stm32f405/system_clock.hpp"
#include "board/stm32f405/systick_clock.hpp"
#include "board/stm32f405/usart_transport.hpp"
#include "drivers/parallel_i2c.hpp"

namespace {
using namespace magtrack::fw;

void write_text(stm32::UsartTransport& out, const char* s) {
  std::size_t n = 0;
  while (s[n] != '\0') ++n;
  out.write(reinterpret_cast<const std::uint8_t*>(s), n);
}
}  // namespace

extern "C" [[noreturn]] void magtrack_main() {
  const stm32::SystemClock clk = stm32::init_system_clock();
  static stm32::SysTickClock clock(clk.core_hz);
  stm32::enable_gpio_clocks(0x7);  // GPIOA, GPIOB, GPIOC

  static stm32::Stm32GpioPort control(board::kControlPort);
  control.make_push_pull_outputs(board::kLed | board::kBatteryHold);
  control.make_inputs_pull_up(board::kButtonP0 | board::kButtonPower);
  static stm32::Stm32GpioPort port_b(stm32::gpio::kPortB);
  port_b.make_alternate(board::kUsartPins, board::kUsartAf);
  static stm32::UsartTransport console(clk.apb2_hz, 115200);

  static stm32::Stm32GpioPort sensor_port(board::kSensorPort);
  sensor_port.make_open_drain_outputs(board::kSensorSdaPins | board::kSensorSclPin);
  static stm32::SpinDelay half_bit(clk.core_hz, 1250);
  static const drivers::ParallelI2cConfig sensor_cfg = board::sensor_bus_config();
  static drivers::ParallelI2c sensors(sensor_port, half_bit, sensor_cfg);
  sensors.release_all();

  write_text(console, "magtrack-fw booting\r\n");
  std::uint32_t last = clock.now_ms();
  bool led = false;
  for (;;) {
    console.poll();
    const std::uint32_t now = clock.now_ms();
    if (now - last >= 500) {
      last = now;
      led = !led;
      control.set_reset(led ? board::kLed : 0, led ? 0 : board::kLed);
    }
  }
}
