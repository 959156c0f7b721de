#include "sim/models/sim_gpio_port.hpp"

#include "sim/models/sim_i2c_device.hpp"

namespace magtrack::fw::sim {

bool SimGpioPort::attach(SimI2cDevice& device, unsigned scl_pin, unsigned sda_pin) {
  if (count_ == kMaxDevices) return false;
  devices_[count_++] = {&device, static_cast<hw::PinMask>(1u << scl_pin), static_cast<hw::PinMask>(1u << sda_pin)};
  propagate();
  return true;
}

hw::PinMask SimGpioPort::levels() const {
  hw::PinMask low = forced_low_;
  for (std::size_t i = 0; i < count_; ++i) {
    const Attached& a = devices_[i];
    if (a.device->pulls_scl_low()) low = static_cast<hw::PinMask>(low | a.scl);
    if (a.device->pulls_sda_low()) low = static_cast<hw::PinMask>(low | a.sda);
  }
  return static_cast<hw::PinMask>(latch_ & ~low);
}

// Lets every device react to the lines until nothing changes any more (a device reacting to an edge
// may move SDA, which the others must see too). The levels are recomputed only after a device changed
// what it pulls low: the same result as recomputing them before every device, at a fraction of the
// cost (this runs for every port access of the bit-banged engine, also inside the QEMU image).
void SimGpioPort::propagate() {
  for (int round = 0; round < 16; ++round) {
    const hw::PinMask before = levels();
    hw::PinMask now = before;
    for (std::size_t i = 0; i < count_; ++i) {
      const Attached& a = devices_[i];
      const bool scl_low = a.device->pulls_scl_low(), sda_low = a.device->pulls_sda_low();
      a.device->on_lines((now & a.scl) != 0, (now & a.sda) != 0);
      if (a.device->pulls_scl_low() != scl_low || a.device->pulls_sda_low() != sda_low) now = levels();
    }
    if (now == before) return;
  }
}

hw::PinMask SimGpioPort::read() {
  ++reads_;
  for (std::size_t i = 0; i < count_; ++i) devices_[i].device->on_poll();
  propagate();
  return levels();
}

void SimGpioPort::set_reset(hw::PinMask set, hw::PinMask reset) {
  ++writes_;
  latch_ = static_cast<hw::PinMask>((latch_ & ~reset) | set);  // set wins, as in BSRR
  propagate();
}

}  // namespace magtrack::fw::sim
