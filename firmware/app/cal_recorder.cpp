#include "app/cal_recorder.hpp"

#include "magtrack/wire.hpp"

namespace magtrack::fw::app {
namespace {
constexpr std::uint8_t kMagic[4] = {'M', 'T', 'C', 'L'};
constexpr std::uint8_t kVersion = 1;
constexpr std::size_t kMaxK = 8;

void put16(std::uint8_t* p, std::uint16_t v) {
  p[0] = static_cast<std::uint8_t>(v & 0xFFu);
  p[1] = static_cast<std::uint8_t>(v >> 8);
}
std::uint16_t get16(const std::uint8_t* p) { return static_cast<std::uint16_t>(p[0] | (p[1] << 8)); }
}  // namespace

hw::EepromStatus CalRecorder::begin(const CalHeader& header) {
  recording_ = false;
  if (header.k == 0 || header.k > kMaxK) return hw::EepromStatus::kOutOfRange;
  header_ = header;
  header_.count = 0;
  const std::uint32_t fit = (eeprom_.size() - kHeaderBytes) / record_bytes();
  capacity_ = static_cast<std::uint16_t>(fit < kMaxRecords ? fit : kMaxRecords);
  const std::uint8_t blank[4] = {0, 0, 0, 0};  // invalidate the previous recording first
  const hw::EepromStatus s = eeprom_.write(0, blank, sizeof blank);
  recording_ = s == hw::EepromStatus::kOk;
  return s;
}

hw::EepromStatus CalRecorder::record(const std::int16_t* xyz) {
  if (!recording_ || full()) return hw::EepromStatus::kOutOfRange;
  std::uint8_t buf[6 * kMaxK];
  for (std::size_t i = 0; i < 3u * header_.k; ++i) put16(buf + 2 * i, static_cast<std::uint16_t>(xyz[i]));
  const hw::EepromStatus s = eeprom_.write(kHeaderBytes + header_.count * record_bytes(), buf, record_bytes());
  if (s == hw::EepromStatus::kOk) ++header_.count;
  return s;
}

hw::EepromStatus CalRecorder::finish() {
  if (!recording_) return hw::EepromStatus::kOk;
  recording_ = false;
  std::uint8_t h[kHeaderBytes] = {};
  h[4] = kVersion;
  h[5] = header_.k;
  h[6] = header_.sensor_map;
  h[7] = header_.range;
  put16(h + 8, header_.rate);
  put16(h + 10, header_.count);
  put16(h + 12, static_cast<std::uint16_t>(header_.temperature));
  const hw::EepromStatus s = eeprom_.write(4, h + 4, kHeaderBytes - 4);
  if (s != hw::EepromStatus::kOk) return s;
  return eeprom_.write(0, kMagic, sizeof kMagic);  // valid only once everything else is in place
}

bool CalRecorder::load(CalHeader& header) {
  std::uint8_t h[kHeaderBytes];
  if (eeprom_.read(0, h, sizeof h) != hw::EepromStatus::kOk) return false;
  for (std::size_t i = 0; i < 4; ++i)
    if (h[i] != kMagic[i]) return false;
  if (h[4] != kVersion || h[5] == 0 || h[5] > kMaxK) return false;
  header.k = h[5];
  header.sensor_map = h[6];
  header.range = h[7];
  header.rate = get16(h + 8);
  header.count = get16(h + 10);
  header.temperature = static_cast<std::int16_t>(get16(h + 12));
  return header.count <= kMaxRecords;
}

hw::EepromStatus CalRecorder::read_record(const CalHeader& header, std::uint16_t i, std::int16_t* xyz) {
  if (i >= header.count || header.k == 0 || header.k > kMaxK) return hw::EepromStatus::kOutOfRange;
  std::uint8_t buf[6 * kMaxK];
  const std::uint32_t n = 6u * header.k;
  const hw::EepromStatus s = eeprom_.read(kHeaderBytes + i * n, buf, n);
  if (s != hw::EepromStatus::kOk) return s;
  for (std::size_t j = 0; j < 3u * header.k; ++j) xyz[j] = static_cast<std::int16_t>(get16(buf + 2 * j));
  return s;
}

bool CalDumper::start() {
  active_ = recorder_ != nullptr && recorder_->load(header_);
  next_ = 0;
  return active_;
}

bool CalDumper::step(hw::ByteTransport& out) {
  if (!active_) return false;
  if (!out.connected()) {  // the host went away: drop the dump rather than wait for it forever
    active_ = false;
    return false;
  }
  const std::size_t n = wire::frame_size(header_.k);
  while (next_ < header_.count && out.writable() >= n) {
    std::int16_t xyz[3 * kMaxK];
    std::uint8_t frame[wire::frame_size(kMaxK)];
    if (recorder_->read_record(header_, next_, xyz) != hw::EepromStatus::kOk) {
      active_ = false;
      return false;
    }
    const std::size_t len = wire::encode_frame(next_, xyz, header_.k, frame, sizeof frame);
    ++next_;
    if (len != 0) out.write(frame, len);
  }
  if (next_ >= header_.count) active_ = false;
  return active_;
}

}  // namespace magtrack::fw::app
