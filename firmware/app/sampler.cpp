#include "app/sampler.hpp"

#include "app/ascii_format.hpp"
#include "magtrack/wire.hpp"

namespace magtrack::fw::app {
namespace {
constexpr std::size_t kMaxFrame = wire::frame_size(hw::kMaxBuses);
constexpr std::size_t kMaxAscii = 8 + hw::kMaxBuses * 3 * 7 + 2;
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
  if (pending_) read_and_send();
  const drivers::SensorErrors e = sensors_.trigger();
  if (e.any()) stats_.last_errors = e;
  pending_ = true;
}

bool Sampler::read_once(hw::Clock& clock) {
  const drivers::SensorErrors e = sensors_.trigger();
  if (e.any()) {
    stats_.last_errors = e;
    ++stats_.sensor_failures;
    ++seq_;
    return false;
  }
  clock.delay_ms(sensors_.config().conversion_wait_ms);
  return read_and_send();
}

bool Sampler::read_and_send() {
  drivers::Ist8308Samples samples{};
  const drivers::SensorErrors e = sensors_.read(samples);
  bool sent = false;
  if (e.any()) {
    stats_.last_errors = e;
    ++stats_.sensor_failures;
  } else {
    sent = send(samples);
  }
  seq_ = (seq_ + 1) % wire::kSeqModulo;
  return sent;
}

bool Sampler::send(const drivers::Ist8308Samples& samples) {
  std::int16_t xyz[3 * hw::kMaxBuses];
  std::size_t k = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    if ((sensors_.sensor_map() & (1u << b)) == 0) continue;
    const std::int16_t v[3] = {samples[b].x, samples[b].y, samples[b].z};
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
