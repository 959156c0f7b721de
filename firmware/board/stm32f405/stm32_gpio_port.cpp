#include "board/stm32f405/stm32_gpio_port.hpp"

namespace magtrack::fw::stm32 {

void enable_gpio_clocks(std::uint32_t port_bits) {
  reg<rcc::kAhb1enr>() |= port_bits;
  const std::uint32_t readback = reg<rcc::kAhb1enr>();  // the clock is on before the first port access
  (void)readback;
}

void Stm32GpioPort::set_field2(std::uintptr_t offset, hw::PinMask pins, std::uint32_t value) {
  std::uint32_t v = gpio::at(base_, offset);
  for (unsigned p = 0; p < 16; ++p) {
    if ((pins & (1u << p)) == 0) continue;
    v = (v & ~(0x3u << (2 * p))) | (value << (2 * p));
  }
  gpio::at(base_, offset) = v;
}

void Stm32GpioPort::make_open_drain_outputs(hw::PinMask pins) {
  set_reset(pins, 0);  // released before the driver turns on
  gpio::at(base_, gpio::kOtyper) |= pins;
  set_field2(gpio::kOspeedr, pins, 0x2);  // fast
  set_field2(gpio::kPupdr, pins, 0x1);    // internal pull-up (the board also has 2.2 k externals)
  set_field2(gpio::kModer, pins, 0x1);
}

void Stm32GpioPort::make_push_pull_outputs(hw::PinMask pins) {
  gpio::at(base_, gpio::kOtyper) &= ~static_cast<std::uint32_t>(pins);
  set_field2(gpio::kModer, pins, 0x1);
}

void Stm32GpioPort::make_inputs_pull_up(hw::PinMask pins) {
  set_field2(gpio::kPupdr, pins, 0x1);
  set_field2(gpio::kModer, pins, 0x0);
}

void Stm32GpioPort::make_analog(hw::PinMask pins) {
  set_field2(gpio::kPupdr, pins, 0x0);
  set_field2(gpio::kModer, pins, 0x3);
}

void Stm32GpioPort::make_alternate(hw::PinMask pins, std::uint32_t af) {
  for (unsigned p = 0; p < 16; ++p) {
    if ((pins & (1u << p)) == 0) continue;
    const std::uintptr_t afr = p < 8 ? gpio::kAfrl : gpio::kAfrh;
    const unsigned shift = 4 * (p % 8);
    gpio::at(base_, afr) = (gpio::at(base_, afr) & ~(0xFu << shift)) | (af << shift);
  }
  set_field2(gpio::kModer, pins, 0x2);
}

}  // namespace magtrack::fw::stm32
