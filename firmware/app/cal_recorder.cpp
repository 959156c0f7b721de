#include "app/cal_recorder.hpp"

#include "magtrack/wire.hpp"

namespace magtrack::fw::app {
namespace {
constexpr std::size_t kMaxK = cal_image::kMaxSensors;
using cal_image::get_u16;
using cal_image::put_u16;
}  // namespace

hw::EepromStatus CalRecorder::begin(const CalHeader& header) {
  recording_ = false;
  if (header.k == 0 || header.k > kMaxK) return hw::EepromStatus::kOutOfRange;
  header_ = header;
  header_.count = 0;
  records_crc_ = cal_image::kCrcInit;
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
  for (std::size_t i = 0; i < 3u * header_.k; ++i) put_u16(buf + 2 * i, static_cast<std::uint16_t>(xyz[i]));
  const hw::EepromStatus s = eeprom_.write(kHeaderBytes + header_.count * record_bytes(), buf, record_bytes());
  if (s == hw::EepromStatus::kOk) {
    ++header_.count;
    records_crc_ = cal_image::crc16(buf, record_bytes(), records_crc_);
  }
  return s;
}

hw::EepromStatus CalRecorder::finish() {
  if (!recording_) return hw::EepromStatus::kOk;
  recording_ = false;
  header_.crc = cal_image::image_crc(header_, records_crc_);
  std::uint8_t h[kHeaderBytes] = {};
  cal_image::encode_header(header_, h);
  const hw::EepromStatus s = eeprom_.write(4, h + 4, kHeaderBytes - 4);
  if (s != hw::EepromStatus::kOk) return s;
  return eeprom_.write(0, h, 4);  // the magic: valid only once everything else is in place
}

bool CalRecorder::load(CalHeader& header) {
  std::uint8_t h[kHeaderBytes];
  if (eeprom_.read(0, h, sizeof h) != hw::EepromStatus::kOk) return false;
  // The header's own checks; the records' CRC is the host's to verify (reading 96 KB back here would
  // take seconds on the bit-banged bus).
  if (cal_image::decode_header(h, sizeof h, header) != cal_image::ImageStatus::kOk) return false;
  return cal_image::image_bytes(header.k, header.count) <= eeprom_.size();
}

hw::EepromStatus CalRecorder::read_record(const CalHeader& header, std::uint16_t i, std::int16_t* xyz) {
  if (i >= header.count || header.k == 0 || header.k > kMaxK) return hw::EepromStatus::kOutOfRange;
  std::uint8_t buf[6 * kMaxK];
  const std::uint32_t n = 6u * header.k;
  const hw::EepromStatus s = eeprom_.read(kHeaderBytes + i * n, buf, n);
  if (s != hw::EepromStatus::kOk) return s;
  for (std::size_t j = 0; j < 3u * header.k; ++j) xyz[j] = static_cast<std::int16_t>(get_u16(buf + 2 * j));
  return s;
}

hw::EepromStatus CalRecorder::read_image(std::uint32_t at, std::uint8_t* out, std::size_t n) {
  return eeprom_.read(at, out, n);
}

bool CalDumper::start() {
  active_ = recorder_ != nullptr && recorder_->load(header_);
  next_ = 0;
  return active_;
}

namespace {

// The step's clock: started at construction; over() once the budget is spent (never without a clock).
class StepTimer {
 public:
  explicit StepTimer(const StepBudget& b) : b_(b), start_us_(b.clock != nullptr ? b.clock->now_us() : 0) {}
  bool over() const { return b_.clock != nullptr && b_.clock->now_us() - start_us_ >= b_.budget_us; }
  // Between two EEPROM reads: the links move what the last one produced.
  void service() const {
    if (b_.links != nullptr) b_.links->poll();
  }

 private:
  const StepBudget& b_;
  std::uint32_t start_us_;
};

}  // namespace

bool CalDumper::step(hw::ByteTransport& out, const StepBudget& budget) {
  if (!active_) return false;
  const StepTimer timer(budget);
  timer.service();  // what start() or the last step left (a header read, a reply line)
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
    timer.service();
    if (timer.over()) break;
  }
  if (next_ >= header_.count) active_ = false;
  return active_;
}

bool CalImageSender::start() {
  CalHeader h;
  active_ = recorder_ != nullptr && recorder_->load(h);
  size_ = active_ ? static_cast<std::uint32_t>(cal_image::image_bytes(h.k, h.count)) : 0;
  next_ = 0;
  failed_ = false;
  return active_;
}

bool CalImageSender::step(hw::ByteTransport& out, const StepBudget& budget) {
  if (!active_) return false;
  const StepTimer timer(budget);
  timer.service();  // what start() or the last step left (a header read, a reply line)
  if (!out.connected()) {
    active_ = false;
    return false;
  }
  std::uint8_t buf[64];
  while (next_ < size_) {
    std::size_t n = out.writable();
    if (n == 0) break;
    if (n > sizeof buf) n = sizeof buf;
    if (n > size_ - next_) n = size_ - next_;
    if (failed_ || recorder_->read_image(next_, buf, n) != hw::EepromStatus::kOk) {
      failed_ = true;  // keep the promised length; the CRC tells the host
      for (std::size_t i = 0; i < n; ++i) buf[i] = 0;
    }
    const std::size_t written = out.write(buf, n);
    next_ += static_cast<std::uint32_t>(written);
    if (written < n) break;
    timer.service();
    if (timer.over()) break;
  }
  if (next_ >= size_) active_ = false;
  return active_;
}

}  // namespace magtrack::fw::app
