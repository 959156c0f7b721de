// A MemoryEeprom (models/memory_eeprom.hpp) that owns host memory of any size, for tests.
#pragma once

#include <cstdint>
#include <vector>

#include "sim/models/memory_eeprom.hpp"

namespace magtrack::fw::sim {

namespace detail {
// Built before MemoryEeprom (a base listed first), so the storage exists when it is handed over.
struct HostEepromStorage {
  explicit HostEepromStorage(std::uint32_t size) : bytes(size) {}
  std::vector<std::uint8_t> bytes;
};
}  // namespace detail

class RamEeprom final : private detail::HostEepromStorage, public MemoryEeprom {
 public:
  explicit RamEeprom(std::uint32_t size) : HostEepromStorage(size), MemoryEeprom(bytes.data(), size) {}
  std::vector<std::uint8_t>& memory() { return bytes; }
};

}  // namespace magtrack::fw::sim
