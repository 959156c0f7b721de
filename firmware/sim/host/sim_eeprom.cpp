#include "sim/host/sim_eeprom.hpp"

namespace magtrack::fw::sim {

SimEeprom::SimEeprom(std::uint8_t chip_select, unsigned busy_polls)
    : SimI2cDevice(static_cast<std::uint8_t>(0x50 | ((chip_select & 0x3u) << 1))),
      mem_(kSize, 0xFF),
      base_(static_cast<std::uint8_t>(0x50 | ((chip_select & 0x3u) << 1))),
      busy_polls_(busy_polls) {}

bool SimEeprom::matches(std::uint8_t addr7) const {
  return (addr7 & 0xFEu) == base_;
}

bool SimEeprom::on_address(std::uint8_t addr7, bool read) {
  if (busy_forever_ || busy_left_ > 0) {
    if (busy_left_ > 0) --busy_left_;
    ++naks_while_busy_;
    return false;
  }
  p0_ = static_cast<std::uint32_t>(addr7 & 1u) << 16;
  if (!read) {
    addr_bytes_ = 0;
    writing_ = false;
  }
  return true;
}

void SimEeprom::on_start() {}

bool SimEeprom::on_write_byte(std::uint8_t byte) {
  if (addr_bytes_ < 2) {
    pointer_ = addr_bytes_ == 0 ? (static_cast<std::uint32_t>(byte) << 8) : (pointer_ | byte);
    ++addr_bytes_;
    if (addr_bytes_ == 2) {
      pointer_ |= p0_;
      page_start_ = pointer_ & ~(kPage - 1);
      page_offset_ = pointer_ & (kPage - 1);
      page_.assign(mem_.begin() + page_start_, mem_.begin() + page_start_ + kPage);
    }
    return true;
  }
  writing_ = true;
  page_[page_offset_] = byte;
  page_offset_ = (page_offset_ + 1) % kPage;  // rolls over inside the page, as the part does
  return true;
}

void SimEeprom::on_stop() {
  if (!writing_) return;
  for (std::uint32_t i = 0; i < kPage; ++i) mem_[page_start_ + i] = page_[i];
  writing_ = false;
  ++write_cycles_;
  busy_left_ = busy_polls_;
  pointer_ = page_start_ + page_offset_;
}

std::uint8_t SimEeprom::on_read_byte() {
  const std::uint8_t v = mem_[pointer_ % kSize];
  pointer_ = (pointer_ + 1) % kSize;
  return v;
}

}  // namespace magtrack::fw::sim
