// Non-volatile byte storage (the calibration-data recorder of paper Section 5).
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::fw::hw {

enum class EepromStatus : std::uint8_t {
  kOk = 0,
  kOutOfRange,  // address + length beyond the device
  kNoDevice,    // no acknowledge at all
  kBusError,    // NAK or timeout in the middle of a transfer
  kWriteTimeout // the device stayed busy (acknowledge polling) longer than its write cycle allows
};

class Eeprom {
 public:
  virtual ~Eeprom() = default;
  virtual std::uint32_t size() const = 0;
  virtual EepromStatus read(std::uint32_t addr, std::uint8_t* data, std::size_t n) = 0;
  virtual EepromStatus write(std::uint32_t addr, const std::uint8_t* data, std::size_t n) = 0;

 protected:
  Eeprom() = default;
  Eeprom(const Eeprom&) = default;
  Eeprom& operator=(const Eeprom&) = default;
};

}  // namespace magtrack::fw::hw
