// 24M01 I2C EEPROM (128 KB, 256-byte pages, 5 ms write cycle) on one bus of an I2cBuses engine:
// the calibration-data store of paper Section 5. Address bit 16 travels in the device address (P0);
// writes are split at page boundaries, and before every transfer the driver polls for the device's
// acknowledge (it NAKs while a write cycle runs), bounded by write_timeout_ms.
#pragma once

#include <cstddef>
#include <cstdint>

#include "hw/clock.hpp"
#include "hw/eeprom.hpp"
#include "hw/i2c_buses.hpp"

namespace magtrack::fw::drivers {

struct Eeprom24m01Config {
  hw::BusMask bus = 0x01;            // the one bus the device sits on
  std::uint8_t chip_select = 0;      // A2, A1 pins (0..3)
  std::uint32_t write_timeout_ms = 10;
  std::uint32_t poll_interval_us = 100;
};

class Eeprom24m01 final : public hw::Eeprom {
 public:
  static constexpr std::uint32_t kSize = 128u * 1024u;
  static constexpr std::uint32_t kPage = 256;
  static constexpr std::uint8_t kBaseAddress = 0x50;

  Eeprom24m01(hw::I2cBuses& bus, hw::Clock& clock, const Eeprom24m01Config& config)
      : bus_(bus), clock_(clock), config_(config) {}

  std::uint32_t size() const override { return kSize; }
  hw::EepromStatus read(std::uint32_t addr, std::uint8_t* data, std::size_t n) override;
  hw::EepromStatus write(std::uint32_t addr, const std::uint8_t* data, std::size_t n) override;
  // Waits for a write cycle in progress to finish.
  hw::EepromStatus sync() { return wait_ready(device_address(0)); }

 private:
  std::uint8_t device_address(std::uint32_t mem_addr) const;
  hw::EepromStatus wait_ready(std::uint8_t dev);

  hw::I2cBuses& bus_;
  hw::Clock& clock_;
  const Eeprom24m01Config& config_;
  bool write_pending_ = false;
};

}  // namespace magtrack::fw::drivers
