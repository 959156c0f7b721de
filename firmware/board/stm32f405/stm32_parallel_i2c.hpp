// The parallel I2C engine on the board's own port and waits (final classes with inline bodies), so
// the compiler inlines every BSRR store, IDR load and cycle-counter wait into the bit loop.
#pragma once

#include "board/stm32f405/stm32_gpio_port.hpp"
#include "board/stm32f405/systick_clock.hpp"
#include "drivers/parallel_i2c.hpp"

namespace magtrack::fw::stm32 {
using Stm32ParallelI2c = drivers::BasicParallelI2c<Stm32GpioPort, CycleDelay>;
}  // namespace magtrack::fw::stm32

namespace magtrack::fw::drivers {
extern template class BasicParallelI2c<stm32::Stm32GpioPort, stm32::CycleDelay>;
}  // namespace magtrack::fw::drivers
