// hw::Eeprom in host memory, any size, with a switch to make it fail: for tests about the users of
// an EEPROM rather than about the bus.
#pragma once

#include <cstdint>
#include <vector>

#include "hw/eeprom.hpp"

namespace magtrack::fw::sim {

class RamEeprom final : public hw::Eeprom {
 public:
  explicit RamEeprom(std::uint32_t size) : mem_(size, 0xFF) {}
  std::uint32_t size() const override { return static_cast<std::uint32_t>(mem_.size()); }
  hw::EepromStatus read(std::uint32_t addr, std::uint8_t* data, std::size_t n) override {
    if (fail) return hw::EepromStatus::kBusError;
    if (addr > size() || n > size() - addr) return hw::EepromStatus::kOutOfRange;
    for (std::size_t i = 0; i < n; ++i) data[i] = mem_[addr + i];
    return hw::EepromStatus::kOk;
  }
  hw::EepromStatus write(std::uint32_t addr, const std::uint8_t* data, std::size_t n) override {
    if (fail) return hw::EepromStatus::kBusError;
    if (addr > size() || n > size() - addr) return hw::EepromStatus::kOutOfRange;
    for (std::size_t i = 0; i < n; ++i) mem_[addr + i] = data[i];
    ++writes;
    return hw::EepromStatus::kOk;
  }
  std::vector<std::uint8_t>& memory() { return mem_; }
  bool fail = false;
  unsigned writes = 0;

 private:
  std::vector<std::uint8_t> mem_;
};

}  // namespace magtrack::fw::sim
