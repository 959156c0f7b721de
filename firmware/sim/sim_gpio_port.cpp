#include "sim/sim_gpio_port.hpp"

#include "sim/sim_i2c_device.hpp"

namespace magtrack::fw::sim {

void SimGpioPort::attach(SimI2cDevice& device, unsigned scl_pin, unsigned sda_pin) {
  devices_.push_back({&device, static_cast<hw::PinMask>(1u << scl_pin), static_cast<hw::PinMask>(1u << sda_pin)});
  propagate();
}

hw::PinMask SimGpioPort::levels() const {
  hw::PinMask low = forced_low_;
  for (const Attached& a : devices_) {
    if (a.device->pulls_scl_low()) low = static_cast<hw::PinMask>(low | a.scl);
    if (a.device->pulls_sda_low()) low = static_cast<hw::PinMask>(low | a.sda);
  }
  return static_cast<hw::PinMask>(latch_ & ~low);
}

// Lets every device react to the lines until nothing changes any more (a device reacting to an edge
// may move SDA, which the others must see too).
void SimGpioPort::propagate() {
  for (int round = 0; round < 16; ++round) {
    const hw::PinMask before = levels();
    for (const Attached& a : devices_) {
      const hw::PinMask now = levels();
      a.device->on_lines((now & a.scl) != 0, (now & a.sda) != 0);
    }
    if (levels() == before) return;
  }
}

hw::PinMask SimGpioPort::read() {
  ++reads_;
  for (const Attached& a : devices_) a.device->on_poll();
  propagate();
  return levels();
}

void SimGpioPort::set_reset(hw::PinMask set, hw::PinMask reset) {
  ++writes_;
  latch_ = static_cast<hw::PinMask>((latch_ & ~reset) | set);  // set wins, as in BSRR
  propagate();
}

}  // namespace magtrack::fw::sim
