// A simulated I2C device with an 8-bit register pointer: the first byte written after the address
// selects the register, further bytes write it with auto-increment; reads return registers from the
// pointer on, with auto-increment. Subclasses give registers their meaning.
#pragma once

#include <array>
#include <cstdint>

#include "sim/models/sim_i2c_device.hpp"

namespace magtrack::fw::sim {

class SimRegisterDevice : public SimI2cDevice {
 public:
  explicit SimRegisterDevice(std::uint8_t addr7) : SimI2cDevice(addr7) {}

  std::uint8_t reg(std::uint8_t r) const { return regs_[r]; }
  void set_reg(std::uint8_t r, std::uint8_t v) { regs_[r] = v; }
  unsigned register_writes() const { return register_writes_; }
  void set_nak_data(bool nak) { nak_data_ = nak; }  // acknowledges the address, NAKs data bytes

 protected:
  virtual void write_reg(std::uint8_t r, std::uint8_t v) { regs_[r] = v; }
  virtual std::uint8_t read_reg(std::uint8_t r) { return regs_[r]; }

  bool on_write_byte(std::uint8_t byte) override;
  std::uint8_t on_read_byte() override { return read_reg(pointer_++); }
  void on_start() override { pointer_set_ = false; }

  std::array<std::uint8_t, 256> regs_{};

 private:
  std::uint8_t pointer_ = 0;
  bool pointer_set_ = false;
  bool nak_data_ = false;
  unsigned register_writes_ = 0;
};

}  // namespace magtrack::fw::sim
