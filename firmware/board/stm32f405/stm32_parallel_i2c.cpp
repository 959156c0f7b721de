#include "board/stm32f405/stm32_parallel_i2c.hpp"

#include "drivers/parallel_i2c_impl.hpp"

namespace magtrack::fw::drivers {
template class BasicParallelI2c<stm32::Stm32GpioPort, stm32::CycleDelay>;
}  // namespace magtrack::fw::drivers
