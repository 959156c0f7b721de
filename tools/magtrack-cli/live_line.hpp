// The compact live view of `track` on stderr: one line, rewritten at most 10 times a second.
#pragma once

#include <chrono>
#include <cstdint>

#include <string>
#include <utility>

#include <magtrack/session.hpp>
#include <magtrack/multi_tracker.hpp>
#include <magtrack/tracker.hpp>

#include "progress_line.hpp"

namespace magtrack::cli {

class LiveLine {
 public:
  explicit LiveLine(bool enabled) : enabled_(enabled), last_(std::chrono::steady_clock::now()) {}
  bool enabled() const { return enabled_; }
  bool due() const {
    return enabled_ && std::chrono::steady_clock::now() - last_ >= std::chrono::milliseconds(100);
  }
  void show(std::uint64_t frames_done, const Pose& pose, double fit_us, std::uint64_t drops, const char* alert);
  // Several magnets: the count and the first two magnets' positions.
  void show(std::uint64_t frames_done, const MultiPose& pose, double fit_us, std::uint64_t drops, const char* alert);
  void clear();

 private:
  void update_rate(std::uint64_t frames_done);
  bool enabled_;
  bool shown_ = false;
  std::chrono::steady_clock::time_point last_;
  std::uint64_t frames_at_last_ = 0;
  double rate_ = 0.0;
};

// Says on stderr when a live source falls silent and when it is back (Session's SilenceObserver), and
// the silent spells in the summary.
class SilenceWarner final : public SilenceObserver {
 public:
  // threshold_ms: the --timeout-ms the warning names (the measured silence depends on when reads wake).
  SilenceWarner(std::string source, double threshold_ms, bool quiet, LiveLine* live = nullptr)
      : source_(std::move(source)), threshold_ms_(threshold_ms), quiet_(quiet), live_(live) {}
  void on_silence(double silent_s) override;
  void on_resumed(double silent_s) override;
  // A progress line on the terminal to clear before a warning (nullptr: none), so the warning starts
  // a line of its own rather than continuing the bar.
  void set_progress_line(ProgressLine* progress) { progress_ = progress; }
  // "  silence   2 silent spells (no byte for --timeout-ms or longer), longest 20.3 s", or nothing.
  static void print_summary(const Session& s);

 private:
  std::string source_;
  double threshold_ms_;
  bool quiet_;
  LiveLine* live_;
  ProgressLine* progress_ = nullptr;
};

}  // namespace magtrack::cli
