#include "pipeline.hpp"

#include <fmt/format.h>

#include <cmath>
#include <cstdio>

namespace magtrack::cli {
namespace {
constexpr double kRadToDeg = 57.29577951308232;
}  // namespace

double TimeHistogram::quantile(double q) const noexcept {
  if (count_ == 0) return std::nan("");
  const auto rank = static_cast<std::uint64_t>(std::ceil(q * static_cast<double>(count_)));
  std::uint64_t seen = 0;
  for (std::size_t i = 0; i < bins_.size(); ++i) {
    seen += bins_[i];
    if (seen >= std::max<std::uint64_t>(rank, 1)) return static_cast<double>(i + 1) / 10.0;
  }
  return static_cast<double>(kBins) / 10.0;
}

const char* status_name(TrackStatus s) {
  switch (s) {
    case TrackStatus::kTracking:
    case TrackStatus::kReacquired: return "converged";
    case TrackStatus::kLost: return "lost";
    case TrackStatus::kMagnetAbsent: return "magnet_absent";
    case TrackStatus::kInvalidFrame: return "invalid_frame";
  }
  return "unknown";
}

PosePipeline::PosePipeline(const SensorArray& array, Calibration calibration, const TrackerOptions& tracker_options,
                           RowWriter& writer, const PipelineOptions& options, TruthSource* truth)
    : calibration_(std::move(calibration)),
      tracker_(array, tracker_options),
      writer_(writer),
      options_(options),
      truth_(truth),
      k_(array.size()),
      field_(array.size()) {
  field_.temperature_c = options_.temperature_c;
}

PosePipeline::~PosePipeline() = default;

void PosePipeline::on_frame(const RawFrame& raw) {
  if (done()) return;
  calibration_.apply(raw, field_);
  field_.temperature_c = options_.temperature_c;
  std::size_t valid = 0;
  for (std::uint8_t v : field_.valid) valid += v != 0 ? 1u : 0u;
  stats_.excluded_readings += k_ - valid;
  if (options_.rate_hz > 0.0) {
    field_.time = static_cast<double>(raw.sequence) / options_.rate_hz;  // device time from the frame counter
  } else {
    if (!have_first_time_) {
      have_first_time_ = true;
      first_time_ns_ = raw.receive_time_ns;
    }
    field_.time = raw.receive_time_ns >= first_time_ns_ ? static_cast<double>(raw.receive_time_ns - first_time_ns_) * 1e-9
                                                        : -static_cast<double>(first_time_ns_ - raw.receive_time_ns) * 1e-9;
  }
  const auto t0 = std::chrono::steady_clock::now();
  const Pose& pose = tracker_.update(field_);
  const auto t1 = std::chrono::steady_clock::now();
  const double fit_us = std::chrono::duration<double, std::micro>(t1 - t0).count();
  last_fit_us_ = fit_us;
  if (pose.status != TrackStatus::kInvalidFrame) stats_.fit_us.add(fit_us);

  const bool have_pose = pose.fit.num_dipoles >= 1 && pose.status != TrackStatus::kInvalidFrame;
  const bool have_model = pose.status != TrackStatus::kInvalidFrame;
  const DipoleFitResult& r = pose.fit;
  const DipoleEstimate& d = r.dipoles[0];
  const double nan = std::nan("");

  const sim::SceneState* truth = truth_ != nullptr ? truth_->truth(raw.sequence) : nullptr;
  double err_mm = nan, crb_mm = nan;
  DipoleState truth_state;
  const bool have_truth = truth != nullptr && !truth->dipoles.empty();
  if (have_truth) {
    truth_state.num_dipoles = 1;
    truth_state.dipoles[0] = truth->dipoles[0];
    truth_state.background = truth->background;
    if (tracker_.fit().cramer_rao_bound(truth_state, &bound_, field_.valid))
      crb_mm = bound_.dipoles[0].sigma_position.norm() * 1e3;
    if (have_pose) err_mm = (d.position - truth_state.dipoles[0].position).norm() * 1e3;
    if (pose.ok() && std::isfinite(err_mm)) {
      stats_.sq_error_sum += err_mm * err_mm;
      ++stats_.error_count;
      if (std::isfinite(crb_mm)) {
        stats_.crb_sum += crb_mm;
        ++stats_.crb_count;
      }
    }
  }

  std::size_t n = 0;
  auto put = [&](double x) { values_[n++] = x; };
  auto v = [&](double x) { put(have_pose ? x : nan); };   // dipole quantities
  auto w = [&](double x) { put(have_model ? x : nan); };  // background model quantities
  put(field_.time);
  put(static_cast<double>(raw.sequence));
  for (int i = 0; i < 3; ++i) v(d.position(i) * 1e3);
  for (int i = 0; i < 3; ++i) v(d.moment(i));
  v(d.moment_magnitude);
  v(d.polar * kRadToDeg);
  v(d.azimuth * kRadToDeg);
  for (int i = 0; i < 3; ++i) w(r.background(i) * 1e6);
  w(r.residual_rms * 1e6);
  w(r.chi2_per_dof);
  for (int i = 0; i < 3; ++i) v(d.sigma_position(i) * 1e3);
  put(static_cast<double>(pending_missing_));
  put(static_cast<double>(pending_rejected_));
  pending_missing_ = pending_rejected_ = 0;
  if (!options_.no_timing) put(fit_us);
  if (options_.truth) {
    for (int i = 0; i < 3; ++i) put(have_truth ? truth_state.dipoles[0].position(i) * 1e3 : nan);
    for (int i = 0; i < 3; ++i) put(have_truth ? truth_state.dipoles[0].moment(i) : nan);
    for (int i = 0; i < 3; ++i) put(have_truth ? truth_state.background(i) * 1e6 : nan);
    put(err_mm);
    put(crb_mm);
  }
  writer_.write(std::span<const double>(values_.data(), n), status_name(pose.status));
  ++stats_.rows;

  if (live_ != nullptr && live_->due()) {
    const DecoderCounters& c = decoder_ != nullptr ? decoder_->counters() : DecoderCounters{};
    live_->show(stats_.rows, pose, fit_us, c.frames_rejected() + c.frames_missing, alert_.empty() ? nullptr : alert_.c_str());
  }
}

void LiveLine::show(std::uint64_t frames_done, const Pose& pose, double fit_us, std::uint64_t drops,
                    const char* alert) {
  const auto now = std::chrono::steady_clock::now();
  const double dt = std::chrono::duration<double>(now - last_).count();
  const double instant = dt > 0.0 ? static_cast<double>(frames_done - frames_at_last_) / dt : 0.0;
  rate_ = rate_ == 0.0 ? instant : 0.7 * rate_ + 0.3 * instant;  // smooths the decoder's chunk bursts
  last_ = now;
  frames_at_last_ = frames_done;
  const DipoleFitResult& r = pose.fit;
  const DipoleEstimate& d = r.dipoles[0];
  fmt::print(stderr,
             "\r\033[K{:7.1f} fr/s  pos ({:7.2f} {:7.2f} {:7.2f}) mm  |m| {:.3e} A m^2  B0 {:5.1f} uT  "
             "res {:.3f} uT  fit {:6.1f} us  drops {}  {}{}{}",
             rate_, d.position.x() * 1e3, d.position.y() * 1e3, d.position.z() * 1e3, d.moment_magnitude,
             r.background.norm() * 1e6, r.residual_rms * 1e6, fit_us, drops, status_name(pose.status),
             alert != nullptr ? "  " : "", alert != nullptr ? alert : "");
  std::fflush(stderr);
  shown_ = true;
}

void LiveLine::clear() {
  if (shown_) fmt::print(stderr, "\r\033[K");
  shown_ = false;
}

}  // namespace magtrack::cli
