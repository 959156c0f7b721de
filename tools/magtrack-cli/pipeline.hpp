// The per-frame path shared by `track` (simulated or from a source) and the benchmarks' CLI twin:
// RawFrame -> Calibration::apply -> Tracker::update -> one output row. A FrameSink, fed by a FrameDecoder.
// No allocation per frame: the field frame, the row values and the fit-time histogram are preallocated.
#pragma once

#include <array>
#include <chrono>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <magtrack/calibration.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/tracker.hpp>

#include "output.hpp"

namespace magtrack::cli {

// Nearest-rank quantiles of fit times from a fixed histogram (0.1 us bins up to 10 ms, then overflow).
class TimeHistogram {
 public:
  TimeHistogram() : bins_(kBins + 1, 0) {}
  void add(double us) noexcept {
    const double b = us * 10.0;
    const std::size_t i = b < 0.0 ? 0 : (b >= static_cast<double>(kBins) ? kBins : static_cast<std::size_t>(b));
    ++bins_[i];
    ++count_;
    sum_ += us;
  }
  std::uint64_t count() const noexcept { return count_; }
  double sum() const noexcept { return sum_; }
  // Upper edge of the bin holding the q-quantile, us (NaN when empty; 10000 for the overflow bin).
  double quantile(double q) const noexcept;

 private:
  static constexpr std::size_t kBins = 100'000;
  std::vector<std::uint64_t> bins_;
  std::uint64_t count_ = 0;
  double sum_ = 0.0;
};

// What the simulated path knows and a real source does not: the truth of a frame.
class TruthSource {
 public:
  virtual ~TruthSource() = default;
  // The scene at that sequence number, or nullptr.
  virtual const sim::SceneState* truth(std::uint64_t sequence) = 0;
};

struct PipelineOptions {
  bool no_timing = false;
  bool truth = false;            // the truth columns (needs a TruthSource)
  double rate_hz = 0.0;          // > 0: time_s = seq / rate; else host receive time since the first frame
  std::uint64_t max_rows = 0;    // stop after this many rows (0: no limit); see done()
  double temperature_c = std::numeric_limits<double>::quiet_NaN();  // the board's, for FieldFrame
};

struct PipelineStats {
  std::uint64_t rows = 0;
  std::uint64_t gaps = 0, missing = 0, rejected = 0;  // decoder events seen
  std::uint64_t excluded_readings = 0;   // sensor readings marked invalid by the calibration
  double sq_error_sum = 0.0;             // mm^2, converged frames with truth
  double crb_sum = 0.0;                  // mm
  std::uint64_t error_count = 0, crb_count = 0;
  std::uint64_t reject_spacing = 0;      // bytes between the last two rejected runs' starts
  TimeHistogram fit_us;
};

class LiveLine;

class PosePipeline final : public FrameSink {
 public:
  PosePipeline(const SensorArray& array, Calibration calibration, const TrackerOptions& tracker_options,
               RowWriter& writer, const PipelineOptions& options, TruthSource* truth = nullptr);
  ~PosePipeline() override;

  void on_frame(const RawFrame& raw) override;
  void on_gap(const SequenceGap& gap) override {
    ++stats_.gaps;
    stats_.missing += gap.missing;
    pending_missing_ += gap.missing;
  }
  void on_reject(const Rejection& r) override {
    ++stats_.rejected;
    ++pending_rejected_;
    // Two rejections in a row: the distance between their starts is a whole run (a wrong K shows here).
    if (have_reject_ && r.stream_offset > last_reject_offset_) stats_.reject_spacing = r.stream_offset - last_reject_offset_;
    have_reject_ = true;
    last_reject_offset_ = r.stream_offset;
  }

  bool done() const noexcept { return options_.max_rows != 0 && stats_.rows >= options_.max_rows; }
  const PipelineStats& stats() const noexcept { return stats_; }
  const Tracker& tracker() const noexcept { return tracker_; }
  const Calibration& calibration() const noexcept { return calibration_; }
  const Pose& last_pose() const noexcept { return tracker_.pose(); }
  double last_fit_us() const noexcept { return last_fit_us_; }
  // Shows the live line on stderr (at most 10 times a second) when `live` is set.
  // An alert the live line shows after the status (e.g. the temperature check's "recalibrate").
  void set_alert(std::string alert) { alert_ = std::move(alert); }
  const std::string& alert() const noexcept { return alert_; }
  void set_live(LiveLine* live, const FrameDecoder* decoder) noexcept {
    live_ = live;
    decoder_ = decoder;
  }

 private:
  Calibration calibration_;
  Tracker tracker_;
  RowWriter& writer_;
  PipelineOptions options_;
  TruthSource* truth_;
  std::size_t k_;
  FieldFrame field_;
  DipoleFitResult bound_;
  std::array<double, 48> values_{};
  PipelineStats stats_;
  std::uint64_t pending_missing_ = 0, pending_rejected_ = 0;
  bool have_reject_ = false;
  std::uint64_t last_reject_offset_ = 0;
  bool have_first_time_ = false;
  std::uint64_t first_time_ns_ = 0;
  double last_fit_us_ = 0.0;
  std::string alert_;
  LiveLine* live_ = nullptr;
  const FrameDecoder* decoder_ = nullptr;
};

// The compact live view on stderr.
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

// The status column: "converged" for an accepted pose (Tracker's tracking or reacquired), else the
// Tracker's reason.
const char* status_name(TrackStatus s);

}  // namespace magtrack::cli
