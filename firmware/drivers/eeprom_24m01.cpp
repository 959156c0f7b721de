#include "drivers/eeprom_24m01.hpp"

namespace magtrack::fw::drivers {
namespace {
std::size_t bus_index(hw::BusMask m) {
  std::size_t b = 0;
  while (b + 1 < hw::kMaxBuses && (m & (1u << b)) == 0) ++b;
  return b;
}
constexpr std::size_t kReadChunk = 64;
}  // namespace

std::uint8_t Eeprom24m01::device_address(std::uint32_t mem_addr) const {
  return static_cast<std::uint8_t>(kBaseAddress | ((config_.chip_select & 0x3u) << 1) | ((mem_addr >> 16) & 1u));
}

hw::EepromStatus Eeprom24m01::wait_ready(std::uint8_t dev) {
  const std::uint32_t start = clock_.now_ms();
  for (;;) {
    const hw::I2cResult r = bus_.write(config_.bus, dev, nullptr, 0);
    if ((r.timeout | r.stuck) != 0) return hw::EepromStatus::kBusError;
    if (r.ok != 0) {
      write_pending_ = false;
      return hw::EepromStatus::kOk;
    }
    if (clock_.now_ms() - start >= config_.write_timeout_ms)
      return write_pending_ ? hw::EepromStatus::kWriteTimeout : hw::EepromStatus::kNoDevice;
    clock_.delay_us(config_.poll_interval_us);
  }
}

hw::EepromStatus Eeprom24m01::read(std::uint32_t addr, std::uint8_t* data, std::size_t n) {
  if (addr > kSize || n > kSize - addr) return hw::EepromStatus::kOutOfRange;
  const std::size_t b = bus_index(config_.bus);
  std::uint8_t rx[hw::kMaxBuses * kReadChunk];
  while (n > 0) {
    // A chunk never crosses the 64 KB boundary (address bit 16 is in the device address).
    std::size_t chunk = n < kReadChunk ? n : kReadChunk;
    const std::uint32_t to_boundary = 0x10000u - (addr & 0xFFFFu);
    if (chunk > to_boundary) chunk = to_boundary;
    const std::uint8_t dev = device_address(addr);
    const hw::EepromStatus ready = wait_ready(dev);
    if (ready != hw::EepromStatus::kOk) return ready;
    const std::uint8_t tx[2] = {static_cast<std::uint8_t>((addr >> 8) & 0xFFu), static_cast<std::uint8_t>(addr & 0xFFu)};
    const hw::I2cResult r = bus_.write_read(config_.bus, dev, tx, 2, rx, chunk);
    if (r.ok == 0) return hw::EepromStatus::kBusError;
    for (std::size_t i = 0; i < chunk; ++i) data[i] = rx[b * chunk + i];
    data += chunk;
    addr += static_cast<std::uint32_t>(chunk);
    n -= chunk;
  }
  return hw::EepromStatus::kOk;
}

hw::EepromStatus Eeprom24m01::write(std::uint32_t addr, const std::uint8_t* data, std::size_t n) {
  if (addr > kSize || n > kSize - addr) return hw::EepromStatus::kOutOfRange;
  std::uint8_t buf[2 + kPage];
  while (n > 0) {
    // A page write wraps inside its page, so never cross a page boundary.
    const std::uint32_t room = kPage - (addr % kPage);
    const std::size_t chunk = n < room ? n : room;
    const std::uint8_t dev = device_address(addr);
    const hw::EepromStatus ready = wait_ready(dev);
    if (ready != hw::EepromStatus::kOk) return ready;
    buf[0] = static_cast<std::uint8_t>((addr >> 8) & 0xFFu);
    buf[1] = static_cast<std::uint8_t>(addr & 0xFFu);
    for (std::size_t i = 0; i < chunk; ++i) buf[2 + i] = data[i];
    const hw::I2cResult r = bus_.write(config_.bus, dev, buf, 2 + chunk);
    if (r.ok == 0) return hw::EepromStatus::kBusError;
    write_pending_ = true;
    data += chunk;
    addr += static_cast<std::uint32_t>(chunk);
    n -= chunk;
  }
  return hw::EepromStatus::kOk;
}

}  // namespace magtrack::fw::drivers
