#include "app/sampler.hpp"

#include "app/ascii_format.hpp"
#include "magtrack/wire.hpp"

namespace magtrack::fw::app {
namespace {
constexpr std::size_t kMaxFrame = wire::frame_size(hw::kMaxSensors);
constexpr std::size_t kMaxAscii = 8 + hw::kMaxSensors * 3 * 7 + 2;
}  // namespace

void Sampler::start() {
  running_ = true;
  pending_ = false;
}

void Sampler::stop() {
  running_ = false;
  pending_ = false;
}

void Sampler::tick() {
  if (!running_) return;
  if (pending_) {
    sensors_.wait_for_conversion(kMaxConversionWaitUs);  // after a late tick this one comes early: keep its frame
    read_and_send();
  }
  const hw::MagnetometerErrors e = sensors_.trigger();
  if (e.any()) stats_.last_errors = e;
  pending_ = true;
}

void Sampler::skip_slots(std::uint32_t slots) {
  if (!running_) return;
  seq_ = static_cast<unsigned>((seq_ + slots % wire::kSeqModulo) % wire::kSeqModulo);
}

bool Sampler::read_once(hw::Clock& clock) {
  const hw::MagnetometerErrors e = sensors_.trigger();
  if (e.any()) {
    stats_.last_errors = e;
    ++stats_.sensor_failures;
    ++seq_;
    return false;
  }
  clock.delay_ms(sensors_.conversion_ms());
  return read_and_send();
}

bool Sampler::read_and_send() {
  hw::MagneticSamples samples{};
  const hw::MagnetometerErrors e = sensors_.read(samples);
  bool sent = false;
  if (e.any()) {
    stats_.last_errors = e;
    ++stats_.sensor_failures;
  } else {
    std::int16_t xyz[3 * hw::kMaxSensors];
    const std::size_t k = pack(samples, xyz);
    sent = recorder_ != nullptr ? store(xyz) : send(xyz, k);
  }
  seq_ = (seq_ + 1) % wire::kSeqModulo;
  return sent;
}

bool Sampler::store(const std::int16_t* xyz) {
  const hw::EepromStatus s = recorder_->record(xyz);
  if (s == hw::EepromStatus::kOk) ++stats_.records;
  else ++stats_.record_failures;
  if (recorder_->full() || s != hw::EepromStatus::kOk) {
    if (recorder_->finish() != hw::EepromStatus::kOk) ++stats_.record_failures;
    recorder_ = nullptr;
    stop();
  }
  return s == hw::EepromStatus::kOk;
}

// The readings of the mapped sensors in map order, clamped to the wire range. Returns K.
std::size_t Sampler::pack(const hw::MagneticSamples& samples, std::int16_t* xyz) {
  std::size_t k = 0;
  for (std::size_t s = 0; s < hw::kMaxSensors; ++s) {
    if ((sensors_.sensor_map() & (1u << s)) == 0) continue;
    const std::int16_t v[3] = {samples[s].x, samples[s].y, samples[s].z};
    for (std::size_t a = 0; a < 3; ++a) {
      std::int16_t c = v[a];
      if (c < wire::kReadingMin || c > wire::kReadingMax) {
        c = static_cast<std::int16_t>(c < 0 ? wire::kReadingMin : wire::kReadingMax);
        ++stats_.clamped;
      }
      xyz[3 * k + a] = c;
    }
    ++k;
  }
  return k;
}

bool Sampler::send(const std::int16_t* xyz, std::size_t k) {
  std::uint8_t buf[kMaxFrame > kMaxAscii ? kMaxFrame : kMaxAscii];
  std::size_t n = 0;
  if (format_ == OutputFormat::kBinary)
    n = wire::encode_frame(seq_, xyz, k, buf, sizeof buf);
  else
    n = format_ascii_frame(seq_, xyz, k, reinterpret_cast<char*>(buf), sizeof buf);
  if (n == 0) return false;
  if (out_.writable() < n) {  // never half a frame
    ++stats_.transport_full;
    return false;
  }
  out_.write(buf, n);
  ++stats_.frames_sent;
  return true;
}

}  // namespace magtrack::fw::app
