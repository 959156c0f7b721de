// The engine on the interfaces (host tests, simulated boards); the board instantiates its own.
#include "drivers/parallel_i2c_impl.hpp"

namespace magtrack::fw::drivers {
template class BasicParallelI2c<hw::GpioPort, hw::BitDelay>;
}  // namespace magtrack::fw::drivers
