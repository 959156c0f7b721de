// Host backend of hw::GpioPort: a simulated open-drain port with pull-ups. Each line's level is high
// unless the master's output latch or an attached simulated device pulls it low (wired AND). Devices
// see every level change, so bit-level I2C slaves can be attached to any (SCL, SDA) pin pair.
// No heap (a fixed table of devices): it also runs inside the QEMU image (board/qemu_netduinoplus2).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

#include "hw/clock.hpp"
#include "hw/gpio_port.hpp"

namespace magtrack::fw::sim {

class SimI2cDevice;

class SimGpioPort final : public hw::GpioPort {
 public:
  static constexpr std::size_t kMaxDevices = 16;  // one per SDA line of a 16-pin port

  hw::PinMask read() override;
  void set_reset(hw::PinMask set, hw::PinMask reset) override;

  // Attaches a device to the lines scl_pin / sda_pin (pin numbers 0..15). The device must outlive the
  // port. False (nothing attached) when the port already has kMaxDevices.
  bool attach(SimI2cDevice& device, unsigned scl_pin, unsigned sda_pin);
  std::size_t devices() const { return count_; }

  hw::PinMask levels() const;            // current line levels, without counting as a read
  hw::PinMask latch() const { return latch_; }
  std::size_t reads() const { return reads_; }
  std::size_t writes() const { return writes_; }
  void force_low(hw::PinMask pins) { forced_low_ = pins; }  // e.g. a short to ground

 private:
  struct Attached {
    SimI2cDevice* device;
    hw::PinMask scl;
    hw::PinMask sda;
  };
  void propagate();

  hw::PinMask latch_ = 0xFFFF;  // output data register: 1 = released
  hw::PinMask forced_low_ = 0;
  std::array<Attached, kMaxDevices> devices_{};
  std::size_t count_ = 0;
  std::size_t reads_ = 0;
  std::size_t writes_ = 0;
};

// Free half-period delay for the host (the simulation is event driven, not timed).
class NoDelay final : public hw::BitDelay {
 public:
  void wait_low() override { ++low_waits; }
  void wait_high() override { ++high_waits; }
  std::size_t low_waits = 0;
  std::size_t high_waits = 0;
};

}  // namespace magtrack::fw::sim
