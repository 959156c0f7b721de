// The compact live view of `track` on stderr: one line, rewritten at most 10 times a second.
#pragma once

#include <chrono>
#include <cstdint>

#include <magtrack/tracker.hpp>

namespace magtrack::cli {

class LiveLine {
 public:
  explicit LiveLine(bool enabled) : enabled_(enabled), last_(std::chrono::steady_clock::now()) {}
  bool enabled() const { return enabled_; }
  bool due() const {
    return enabled_ && std::chrono::steady_clock::now() - last_ >= std::chrono::milliseconds(100);
  }
  void show(std::uint64_t frames_done, const Pose& pose, double fit_us, std::uint64_t drops, const char* alert);
  void clear();

 private:
  bool enabled_;
  bool shown_ = false;
  std::chrono::steady_clock::time_point last_;
  std::uint64_t frames_at_last_ = 0;
  double rate_ = 0.0;
};

}  // namespace magtrack::cli
