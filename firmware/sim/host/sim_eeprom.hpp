// A simulated 24M01 (128 KB I2C EEPROM): device addresses 0x50 | A2A1 << 1 | P0 (address bit 16),
// two address bytes, page writes that wrap inside their 256-byte page, sequential reads, and a write
// cycle during which it NAKs its address (for `busy_polls` address attempts).
#pragma once

#include <cstdint>
#include <vector>

#include "sim/models/sim_i2c_device.hpp"

namespace magtrack::fw::sim {

class SimEeprom final : public SimI2cDevice {
 public:
  static constexpr std::uint32_t kSize = 128u * 1024u;
  static constexpr std::uint32_t kPage = 256;

  explicit SimEeprom(std::uint8_t chip_select = 0, unsigned busy_polls = 3);

  std::vector<std::uint8_t>& memory() { return mem_; }
  unsigned write_cycles() const { return write_cycles_; }
  unsigned naks_while_busy() const { return naks_while_busy_; }
  void set_busy_forever(bool b) { busy_forever_ = b; }

 protected:
  bool matches(std::uint8_t addr7) const override;
  bool on_address(std::uint8_t addr7, bool read) override;
  bool on_write_byte(std::uint8_t byte) override;
  std::uint8_t on_read_byte() override;
  void on_start() override;
  void on_stop() override;

 private:
  std::vector<std::uint8_t> mem_;
  std::uint8_t base_;
  unsigned busy_polls_;
  unsigned busy_left_ = 0;
  bool busy_forever_ = false;
  std::uint32_t pointer_ = 0;
  std::uint32_t page_start_ = 0;
  unsigned addr_bytes_ = 0;
  std::uint32_t p0_ = 0;  // address bit 16 from the last device address
  std::vector<std::uint8_t> page_;
  std::uint32_t page_offset_ = 0;
  bool writing_ = false;
  unsigned write_cycles_ = 0;
  unsigned naks_while_busy_ = 0;
};

}  // namespace magtrack::fw::sim
