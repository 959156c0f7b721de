// hw::Eeprom in memory, with a switch to make it fail: for the users of an EEPROM rather than the bus.
// MemoryEeprom works on storage its owner gives (no heap: the QEMU image's EEPROM is a static array);
// sim/host/ram_eeprom.hpp's RamEeprom owns host memory of any size, for tests.
#pragma once

#include <cstddef>
#include <cstdint>

#include "hw/eeprom.hpp"

namespace magtrack::fw::sim {

class MemoryEeprom : public hw::Eeprom {
 public:
  // Erased (0xFF) on construction, like a new chip.
  MemoryEeprom(std::uint8_t* storage, std::uint32_t size) : mem_(storage), size_(size) {
    for (std::uint32_t i = 0; i < size_; ++i) mem_[i] = 0xFF;
  }
  MemoryEeprom(const MemoryEeprom&) = delete;
  MemoryEeprom& operator=(const MemoryEeprom&) = delete;

  std::uint32_t size() const override { return size_; }
  hw::EepromStatus read(std::uint32_t addr, std::uint8_t* data, std::size_t n) override {
    if (fail) return hw::EepromStatus::kBusError;
    if (addr > size_ || n > size_ - addr) return hw::EepromStatus::kOutOfRange;
    for (std::size_t i = 0; i < n; ++i) data[i] = mem_[addr + i];
    return hw::EepromStatus::kOk;
  }
  hw::EepromStatus write(std::uint32_t addr, const std::uint8_t* data, std::size_t n) override {
    if (fail) return hw::EepromStatus::kBusError;
    if (addr > size_ || n > size_ - addr) return hw::EepromStatus::kOutOfRange;
    for (std::size_t i = 0; i < n; ++i) mem_[addr + i] = data[i];
    ++writes;
    return hw::EepromStatus::kOk;
  }
  bool fail = false;
  unsigned writes = 0;

 private:
  std::uint8_t* mem_;
  std::uint32_t size_;
};

}  // namespace magtrack::fw::sim
