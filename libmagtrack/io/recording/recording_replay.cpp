// RecordingReplay: a recording as a Transport (recording.hpp). Standard library only.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <utility>

#include "magtrack/error.hpp"
#include "magtrack/recording.hpp"
#include "transport/pacing.hpp"

namespace magtrack {

bool ReplayOptions::IsValid(std::string* error) const {
  if (!(speed > 0.0) || !std::isfinite(speed)) {
    if (error != nullptr) *error = "replay speed must be a positive number (1: as recorded)";
    return false;
  }
  if (max_wait.count() <= 0 || max_wait > std::chrono::hours(1)) {
    if (error != nullptr) *error = "replay max_wait must be positive and at most an hour";
    return false;
  }
  return true;
}

RecordingReplay::RecordingReplay(const std::filesystem::path& path, ReplayOptions options)
    : RecordingReplay(std::make_unique<RecordingReader>(path), "rec:" + path.string(), options) {}

RecordingReplay::RecordingReplay(std::unique_ptr<RecordingReader> reader, std::string description,
                                 ReplayOptions options)
    : reader_(std::move(reader)), description_(std::move(description)), options_(options) {
  std::string why;
  if (!reader_) throw Error("replay: no reader");
  if (!options_.IsValid(&why)) throw Error(why);
}

ReadResult RecordingReplay::read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept {
  if (ended_) return {0, ReadStatus::kEnd, 0};
  if (out.empty()) return {0, ReadStatus::kTimeout, 0};
  if (!have_chunk_) {
    if (!reader_->next(chunk_)) {
      ended_ = true;
      return {0, ReadStatus::kEnd, 0};
    }
    have_chunk_ = true;
    used_ = 0;
  }
  if (options_.realtime && used_ == 0) {
    const std::uint64_t now = steady_now_ns();
    if (!paced_start_) {
      paced_start_ = true;
      first_time_ns_ = chunk_.receive_time_ns;
      wall_start_ns_ = now;
    }
    // Recorded times that go backwards (clock steps, edited files) are delivered at once.
    const std::uint64_t since = chunk_.receive_time_ns > first_time_ns_ ? chunk_.receive_time_ns - first_time_ns_ : 0;
    const std::uint64_t paced = since > skipped_ns_ ? since - skipped_ns_ : 0;
    // In double (a jump of 1e18 ns at speed 0.001 overflows 64 bits), clamped below 2^63.
    const double wait_ns = std::min(static_cast<double>(paced) / options_.speed, 9.0e18);
    std::uint64_t due = wall_start_ns_ + static_cast<std::uint64_t>(wait_ns);
    const auto cap_ns = static_cast<std::uint64_t>(std::chrono::nanoseconds(options_.max_wait).count());
    if (due > now + cap_ns) {
      // The recorded time jumps further than the longest wait: wait that long, skip (and count) the rest.
      const double excess_ns = static_cast<double>(due - (now + cap_ns));
      skipped_ns_ += static_cast<std::uint64_t>(std::min(excess_ns * options_.speed, 9.0e18));
      due = now + cap_ns;
      ++waits_capped_;
    }
    if (!io_detail::sleep_until_due(now, due, timeout)) return {0, ReadStatus::kTimeout, 0};
  }
  const std::size_t n = std::min(out.size(), chunk_.bytes.size() - used_);
  std::memcpy(out.data(), chunk_.bytes.data() + used_, n);
  used_ += n;
  bytes_read_ += n;
  if (used_ == chunk_.bytes.size()) have_chunk_ = false;
  return {n, ReadStatus::kData, chunk_.receive_time_ns};
}

void RecordingReplay::write(std::span<const std::uint8_t> /*bytes*/) {
  throw Error(description_ + ": a recording is read-only; commands go to a live device");
}

TransportCounters RecordingReplay::counters() const {
  TransportCounters c;
  c.bytes_read = bytes_read_;
  c.bytes_dropped = reader_->stats().damaged_bytes + reader_->stats().tail_bytes;
  c.waits_capped = waits_capped_;
  c.skipped_s = static_cast<double>(skipped_ns_) * 1e-9;
  return c;
}

}  // namespace magtrack
