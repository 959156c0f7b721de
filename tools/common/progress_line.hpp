// Progress of long work on stderr, shared by the tools (magtrack-cli record, track, download, update;
// magtrack-calibrate): "  record [################........................]  41 %  4100 / 10000 frames".
//
// Shown on a terminal (stderr a tty) unless quiet; --progress shows it anywhere (a pipe, a log), and
// --no-progress never. On a terminal the line is redrawn in place ('\r') at most 10 times a second;
// elsewhere each update is a line of its own, at most one a second, so a log stays short. The last
// state is always drawn and the line always ends with a newline (finish(), also from the destructor).
// Output that is not a terminal is therefore unchanged unless --progress is given.
//
// Hot loops (a frame loop at a million frames a second) call tick() per item: a countdown, and a clock
// read only every `stride` items, the stride adapted so that the clock is read about every 10 ms.
#pragma once

#include <unistd.h>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <string>

namespace magtrack::cli {

enum class ProgressMode { kAuto, kOn, kOff };

// --progress / --no-progress as a mode (both given: the last one wins is CLI11's business; here: on).
inline ProgressMode progress_mode(bool on, bool off) {
  if (on) return ProgressMode::kOn;
  return off ? ProgressMode::kOff : ProgressMode::kAuto;
}

// Whether to show progress: asked for, or (auto) stderr is a terminal and the run is not quiet.
inline bool progress_wanted(ProgressMode mode, bool quiet) {
  if (mode == ProgressMode::kOn) return true;
  if (mode == ProgressMode::kOff || quiet) return false;
  return ::isatty(STDERR_FILENO) == 1;
}

// --progress / --no-progress (tools/common/progress_line.hpp): progress on stderr when it is a terminal,
// unless quiet; --progress shows it anywhere (a pipe, a log), --no-progress never.
inline void add_progress_options(CLI::App* cmd, ProgressMode& mode, const char* what) {
  CLI::Option* on = cmd->add_flag_callback("--progress", [&mode] { mode = ProgressMode::kOn; },
                                           fmt::format("Show {} on stderr even when it is not a terminal", what));
  CLI::Option* off = cmd->add_flag_callback("--no-progress", [&mode] { mode = ProgressMode::kOff; },
                                            fmt::format("Never show {} (default: on a terminal, unless -q)", what));
  on->excludes(off);
}

class ProgressLine {
 public:
  enum class Unit { kCount, kBytes, kSeconds };

  // label: what runs ("record", "erase"); unit_name: for kCount ("frames", "sectors", "readings").
  ProgressLine(bool shown, std::string label, Unit unit = Unit::kCount, std::string unit_name = {})
      : shown_(shown),
        terminal_(shown && ::isatty(STDERR_FILENO) == 1),
        label_(std::move(label)),
        unit_(unit),
        unit_name_(std::move(unit_name)),
        start_(std::chrono::steady_clock::now()) {}
  ~ProgressLine() { finish(); }
  ProgressLine(const ProgressLine&) = delete;
  ProgressLine& operator=(const ProgressLine&) = delete;

  bool shown() const noexcept { return shown_; }

  // Per item of a hot loop: true when an update is due (about every 100 ms on a terminal, 1 s
  // elsewhere). Reads the clock once every stride_ calls only.
  bool tick() noexcept {
    if (!shown_ || --countdown_ > 0) return false;
    const auto now = std::chrono::steady_clock::now();
    // Aim the next clock read about 10 ms ahead at the rate seen since the last one.
    const double dt = std::chrono::duration<double>(now - last_check_).count();
    last_check_ = now;
    const double per_s = dt > 0.0 ? static_cast<double>(stride_) / dt : 1e9;
    stride_ = static_cast<std::int64_t>(std::clamp(per_s * 0.01, 1.0, 65536.0));
    countdown_ = stride_;
    return now - last_draw_ >= interval();
  }

  // done of total (total <= 0: not known). Drawn when due, or when done reaches the total.
  void update(double done, double total) {
    if (!shown_) return;
    const auto now = std::chrono::steady_clock::now();
    const bool complete = total > 0.0 && done >= total;
    if (drawn_ && !complete && now - last_draw_ < interval()) return;
    if (complete && drawn_ && done == last_done_ && total == last_total_) return;  // already drawn
    draw(done, total, now);
  }

  // Another phase on a line of its own (the firmware update's erase, write, verify).
  void next_phase(std::string label, Unit unit, std::string unit_name = {}) {
    finish();
    label_ = std::move(label);
    unit_ = unit;
    unit_name_ = std::move(unit_name);
    start_ = std::chrono::steady_clock::now();
    finished_ = false;
  }

  // Removes the line (a terminal) so that a message can be printed; the next update draws it again.
  void clear() {
    if (terminal_ && open_) fmt::print(stderr, "\r{:{}}\r", "", width_);
    open_ = false;
  }

  // The last state drawn again if it changed, and the line ended. Idempotent.
  void finish() {
    if (!shown_ || finished_) return;
    finished_ = true;
    if (pending_) draw(pending_done_, pending_total_, std::chrono::steady_clock::now());
    if (terminal_ && open_) fmt::print(stderr, "\n");
    std::fflush(stderr);
    open_ = false;
  }

  // The state to draw at finish() when update() was not called with it (the loop ended between ticks).
  void set_final(double done, double total) {
    if (!shown_) return;
    if (drawn_ && done == last_done_ && total == last_total_) return;
    pending_ = true;
    pending_done_ = done;
    pending_total_ = total;
  }

 private:
  std::chrono::steady_clock::duration interval() const {
    return terminal_ ? std::chrono::milliseconds(100) : std::chrono::milliseconds(1000);
  }

  std::string amount(double x) const {
    switch (unit_) {
      case Unit::kBytes:
        if (x >= 1e9) return fmt::format("{:.2f} GB", x * 1e-9);
        if (x >= 1e6) return fmt::format("{:.1f} MB", x * 1e-6);
        if (x >= 1e4) return fmt::format("{:.0f} kB", x * 1e-3);
        return fmt::format("{:.0f} B", x);
      case Unit::kSeconds: return fmt::format("{:.1f} s", x);
      case Unit::kCount: break;
    }
    return fmt::format("{:.0f}", x);
  }

  void draw(double done, double total, std::chrono::steady_clock::time_point now) {
    constexpr int kWidth = 40;
    std::string line;
    const std::string name = unit_ == Unit::kCount && !unit_name_.empty() ? " " + unit_name_ : std::string();
    const double elapsed = std::chrono::duration<double>(now - start_).count();
    if (total > 0.0) {
      const double f = std::clamp(done / total, 0.0, 1.0);
      const int filled = static_cast<int>(f * kWidth);
      line = fmt::format("  {:<6} [{}{}] {:3.0f} %  {} / {}{}", label_, std::string(static_cast<std::size_t>(filled), '#'),
                         std::string(static_cast<std::size_t>(kWidth - filled), '.'), 100.0 * f, amount(done),
                         amount(total), name);
    } else {
      line = fmt::format("  {:<6} {}{}", label_, amount(done), name);
    }
    line += fmt::format("  {:.1f} s", elapsed);
    if (terminal_) {
      const std::size_t n = line.size();
      if (n < width_) line.append(width_ - n, ' ');  // cover a longer line drawn before
      width_ = n;
      fmt::print(stderr, "\r{}", line);
      open_ = true;
    } else {
      fmt::print(stderr, "{}\n", line);
    }
    std::fflush(stderr);
    drawn_ = true;
    pending_ = false;
    last_done_ = done;
    last_total_ = total;
    last_draw_ = now;
  }

  bool shown_;
  bool terminal_;
  std::string label_;
  Unit unit_;
  std::string unit_name_;
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_draw_{};
  std::chrono::steady_clock::time_point last_check_ = std::chrono::steady_clock::now();
  std::int64_t countdown_ = 1, stride_ = 1;
  bool drawn_ = false, open_ = false, finished_ = false, pending_ = false;
  double last_done_ = -1.0, last_total_ = -1.0, pending_done_ = 0.0, pending_total_ = 0.0;
  std::size_t width_ = 0;
};

}  // namespace magtrack::cli
