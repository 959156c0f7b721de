// One GPIO port seen as 16 lines at once: the narrow interface the bit-banged I2C engine drives.
// Target backend: board/stm32f405/stm32_gpio_port.hpp (IDR/BSRR). Host backend: sim/models/sim_gpio_port.hpp.
#pragma once

#include <cstdint>

namespace magtrack::fw::hw {

using PinMask = std::uint16_t;  // bit n = pin n of the port

class GpioPort {
 public:
  virtual ~GpioPort() = default;

  // Levels of all 16 pins, sampled at one instant (one IDR read).
  virtual PinMask read() = 0;

  // One atomic write (one BSRR store): pins in `set` go high (open drain: released), pins in `reset`
  // go low. A pin in both masks is set, as on the STM32.
  virtual void set_reset(PinMask set, PinMask reset) = 0;

 protected:
  GpioPort() = default;
  GpioPort(const GpioPort&) = default;
  GpioPort& operator=(const GpioPort&) = default;
};

}  // namespace magtrack::fw::hw
