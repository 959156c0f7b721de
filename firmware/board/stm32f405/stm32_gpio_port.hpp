// hw::GpioPort on an STM32F4 port: read() is one IDR load, set_reset() one BSRR store.
#pragma once

#include <cstdint>

#include "board/stm32f405/registers.hpp"
#include "hw/gpio_port.hpp"

namespace magtrack::fw::stm32 {

class Stm32GpioPort final : public hw::GpioPort {
 public:
  explicit Stm32GpioPort(std::uintptr_t base) : base_(base) {}

  hw::PinMask read() override { return static_cast<hw::PinMask>(gpio::at(base_, gpio::kIdr) & 0xFFFFu); }
  void set_reset(hw::PinMask set, hw::PinMask reset) override {
    // BSRR: set wins over reset for a pin in both masks.
    gpio::at(base_, gpio::kBsrr) = static_cast<std::uint32_t>(set) | (static_cast<std::uint32_t>(reset) << 16);
  }

  // Pin configuration (done once at init).
  void make_open_drain_outputs(hw::PinMask pins);  // output, open drain, pull-up, high speed, released
  void make_push_pull_outputs(hw::PinMask pins);
  void make_inputs_pull_up(hw::PinMask pins);
  void make_alternate(hw::PinMask pins, std::uint32_t af);
  void make_analog(hw::PinMask pins);

 private:
  void set_field2(std::uintptr_t offset, hw::PinMask pins, std::uint32_t value);
  std::uintptr_t base_;
};

// Enables the AHB1 clock of GPIO ports A (bit 0), B (1), C (2)...
void enable_gpio_clocks(std::uint32_t port_bits);

}  // namespace magtrack::fw::stm32
