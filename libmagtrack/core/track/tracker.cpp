#include "magtrack/tracker.hpp"

#include <Eigen/Dense>
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "magtrack/cold_start.hpp"
#include "magtrack/error.hpp"
#include "track/track_common.hpp"

namespace magtrack {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
using track_detail::kMicro;

}  // namespace

const char* to_string(TrackStatus s) {
  switch (s) {
    case TrackStatus::kTracking: return "tracking";
    case TrackStatus::kReacquired: return "reacquired";
    case TrackStatus::kLost: return "lost";
    case TrackStatus::kMagnetAbsent: return "magnet_absent";
    case TrackStatus::kInvalidFrame: return "invalid_frame";
  }
  return "unknown";
}

bool TrackerOptions::IsValid(std::string* error) const {
  std::size_t sensors = 64;
  if (!fit.sensor_noise_sigma.empty()) sensors = fit.sensor_noise_sigma.size();
  else if (!fit.sensor_weight.empty()) sensors = fit.sensor_weight.size();
  return IsValid(sensors, error);
}

bool TrackerOptions::IsValid(std::size_t sensors, std::string* error) const {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  if (!fit.IsValid(sensors, error)) return false;
  if (fit.num_dipoles != 1) return fail(fmt::format("fit.num_dipoles = {}: the tracker follows one magnet", fit.num_dipoles));
  if (!volume_min.allFinite() || !volume_max.allFinite() || !(volume_min.array() <= volume_max.array()).all())
    return fail("volume_min/volume_max: need finite corners with volume_min <= volume_max on every axis");
  if (!(volume_margin >= 0 && std::isfinite(volume_margin))) return fail("volume_margin must be >= 0 (m)");
  if (!(grid_spacing > 0 && std::isfinite(grid_spacing))) return fail("grid_spacing must be positive (m)");
  const Eigen::Vector3d extent = volume_max - volume_min;
  double points = 1.0;
  for (int i = 0; i < 3; ++i) points *= std::round(extent[i] / grid_spacing) + 1.0;
  if (points > 1e6) return fail(fmt::format("grid_spacing gives {:.0f} grid points (limit 1e6)", points));
  if (!(near_sensor_radius >= 0 && std::isfinite(near_sensor_radius)) ||
      !(near_sensor_spacing >= 0 && std::isfinite(near_sensor_spacing)))
    return fail("near_sensor_radius and near_sensor_spacing must be >= 0 (m)");
  if (near_sensor_radius > 0 && near_sensor_spacing > 0 && near_sensor_radius / near_sensor_spacing > 50)
    return fail("near_sensor_radius / near_sensor_spacing > 50: too many near-field grid points");
  if (!(grid_min_sensor_distance >= 0 && std::isfinite(grid_min_sensor_distance)))
    return fail("grid_min_sensor_distance must be >= 0 (m)");
  if (cold_start_candidates < 1) return fail("cold_start_candidates must be >= 1");
  if (!(expected_moment >= 0 && std::isfinite(expected_moment))) return fail("expected_moment must be >= 0 (A m^2)");
  if (!(loss_tail_probability > 0 && loss_tail_probability < 0.5))
    return fail("loss_tail_probability must be in (0, 0.5)");
  if (!(max_chi2_per_dof >= 0 && std::isfinite(max_chi2_per_dof))) return fail("max_chi2_per_dof must be >= 0");
  if (!(max_moment_ratio >= 0 && std::isfinite(max_moment_ratio))) return fail("max_moment_ratio must be >= 0");
  if (!(min_moment >= 0 && std::isfinite(min_moment))) return fail("min_moment must be >= 0 (A m^2)");
  if (!motion.IsValid(error)) return false;
  return true;
}

struct Tracker::Impl {
  TrackerOptions options;
  ColdStart cold;  // the search without a prior pose; its DipoleFit is the warm start's too
  DipoleFit& fit;
  MotionFilter motion;
  std::size_t k = 0;  // sensors
  track_detail::FitAcceptance acceptance;
  track_detail::WeightedReadings readings;  // this frame's, for the background-only test

  Pose pose;
  TrackerCounters counters;
  bool have_state = false;
  DipoleState state;
  int history = 0;  // good poses in prev_position (0..2), for the velocity prediction
  Eigen::Vector3d prev_position[2];
  double prev_time[2] = {0.0, 0.0};
  std::uint64_t prev_sequence[2] = {0, 0};

  DipoleFitResult scratch;
  DipoleFitResult cold_best;
  DipoleState seed;

  Impl(SensorArray a, TrackerOptions o)
      : options(std::move(o)), cold(std::move(a), options), fit(cold.fit()), motion(options.motion) {
    k = fit.array().size();
    acceptance = track_detail::FitAcceptance(options, k);
    readings = track_detail::WeightedReadings(fit.array(), options.fit);
    prev_position[0] = prev_position[1] = Eigen::Vector3d::Zero();
  }

  double thr(int dof) const { return acceptance.threshold(dof); }
  bool acceptable(const DipoleFitResult& r) const { return acceptance.acceptable(r); }
  bool better(const DipoleFitResult& a, const DipoleFitResult& b) const { return acceptance.better(a, b); }
  bool load(const FieldFrame& frame) { return readings.load(frame, options.fit.num_parameters()); }
  bool background_fixed() const { return options.fit.background_model == BackgroundModel::kFixed; }

  // Background-only model on the loaded frame: chi2 and dof; *b0 in tesla.
  double background_only(Eigen::Vector3d* b0, int* dof) const {
    double s_sum = 0.0;
    Eigen::Vector3d sb = Eigen::Vector3d::Zero();
    for (int u = 0; u < readings.count; ++u) {
      const double s = readings.s[static_cast<std::size_t>(readings.used[static_cast<std::size_t>(u)])];
      s_sum += s;
      sb.noalias() += s * readings.b[static_cast<std::size_t>(u)];
    }
    Eigen::Vector3d mean = sb / s_sum;
    if (background_fixed()) mean = options.fit.background_vector * kMicro;
    double chi2 = 0.0;
    for (int u = 0; u < readings.count; ++u)
      chi2 += readings.s[static_cast<std::size_t>(readings.used[static_cast<std::size_t>(u)])] *
              (readings.b[static_cast<std::size_t>(u)] - mean).squaredNorm();
    *dof = 3 * readings.count - (background_fixed() ? 0 : 3);
    *b0 = mean / kMicro;
    return chi2;
  }

  void remember(const DipoleFitResult& r, const FieldFrame& frame, bool continuing) {
    state = r.state();
    have_state = true;
    if (!continuing) history = 0;
    if (history == 2) {
      prev_position[0] = prev_position[1];
      prev_time[0] = prev_time[1];
      prev_sequence[0] = prev_sequence[1];
      history = 1;
    }
    const auto h = static_cast<std::size_t>(history);
    prev_position[h] = r.dipoles[0].position;
    prev_time[h] = frame.time;
    prev_sequence[h] = frame.sequence;
    ++history;
  }

  void drop() {
    have_state = false;
    history = 0;
  }

  // The warm-start seed, with the motion filter's or the constant-velocity prediction when on and possible.
  bool predict(const FieldFrame& frame) {
    seed = state;
    if (motion.enabled()) return motion.predict(frame.time, frame.sequence, &seed.dipoles[0]);
    if (!options.predict_velocity || history < 2) return false;
    const double dt01 = prev_time[1] - prev_time[0];
    const double dt12 = frame.time - prev_time[1];
    double ratio = 0.0;
    if (dt01 > 0 && dt12 > 0 && std::isfinite(dt01) && std::isfinite(dt12)) {
      ratio = dt12 / dt01;
    } else if (prev_sequence[1] > prev_sequence[0] && frame.sequence > prev_sequence[1]) {
      ratio = static_cast<double>(frame.sequence - prev_sequence[1]) /
              static_cast<double>(prev_sequence[1] - prev_sequence[0]);
    } else {
      ratio = 1.0;
    }
    ratio = std::min(ratio, 10.0);
    seed.dipoles[0].position = prev_position[1] + ratio * (prev_position[1] - prev_position[0]);
    return true;
  }

  void set_background_pose(const Eigen::Vector3d& b0, double chi2, int dof) {
    DipoleFitResult& r = pose.fit;
    r.termination = FitTermination::kConverged;
    r.num_dipoles = 0;
    r.background = b0;
    r.chi2 = chi2;
    r.num_residuals = 3 * readings.count;
    r.num_parameters = r.num_residuals - dof;
    r.dof = dof;
    r.chi2_per_dof = dof > 0 ? chi2 / dof : kNaN;
    r.iterations = 0;
    r.initial_chi2 = chi2;
    r.residual_rms = kNaN;
    r.covariance.resize(0, 0);
  }

  const Pose& update(const FieldFrame& frame) {
    ++counters.frames;
    pose.sequence = frame.sequence;
    pose.time = frame.time;
    pose.cold_start = false;
    pose.predicted = false;
    pose.fits = 0;
    pose.background_only_chi2_per_dof = kNaN;
    if (!load(frame)) {
      pose.status = TrackStatus::kInvalidFrame;
      motion_miss(frame);
      pose.fit.termination = FitTermination::kInvalidInput;
      pose.fit.num_dipoles = 0;
      ++counters.invalid;
      return pose;
    }
    Eigen::Vector3d b0;
    int bg_dof = 0;
    const double bg_chi2 = background_only(&b0, &bg_dof);
    pose.background_only_chi2_per_dof = bg_dof > 0 ? bg_chi2 / bg_dof : kNaN;
    if (bg_dof > 0 && bg_chi2 / bg_dof <= thr(bg_dof)) {
      set_background_pose(b0, bg_chi2, bg_dof);
      pose.status = TrackStatus::kMagnetAbsent;
      ++counters.absent;
      drop();
      motion_miss(frame);
      return pose;
    }
    if (have_state) {
      ++counters.warm_fits;
      pose.predicted = predict(frame);
      fit.fit(frame, seed, &pose.fit);
      ++pose.fits;
      bool good = acceptable(pose.fit);
      if (!good && pose.predicted) {
        seed = state;
        fit.fit(frame, seed, &scratch);
        ++pose.fits;
        if (better(scratch, pose.fit)) pose.fit = scratch;
        good = acceptable(pose.fit);
      }
      if (good) return finish_good(frame, TrackStatus::kTracking);
    }
    pose.cold_start = true;
    ++counters.cold_starts;
    const bool warm_tried = pose.fits > 0;
    const bool good = cold.search(frame, &cold_best, &pose.fits);
    if (!warm_tried || better(cold_best, pose.fit)) pose.fit = cold_best;
    if (good) return finish_good(frame, TrackStatus::kReacquired);
    pose.status = TrackStatus::kLost;
    ++counters.losses;
    drop();
    motion_miss(frame);
    return pose;
  }

  // The motion filter's part of a frame without an accepted fit.
  void motion_miss(const FieldFrame& frame) {
    if (!motion.enabled()) return;
    motion.miss(frame.time, frame.sequence);
    pose.motion = motion.estimate();
    pose.smoothed = motion.smoothed();
  }

  const Pose& finish_good(const FieldFrame& frame, TrackStatus status) {
    if (pose.fit.dipoles[0].moment_magnitude < options.min_moment) {
      pose.status = TrackStatus::kMagnetAbsent;
      ++counters.absent;
      drop();
      motion_miss(frame);
      return pose;
    }
    pose.status = status;
    if (status == TrackStatus::kTracking) ++counters.tracked; else ++counters.reacquired;
    remember(pose.fit, frame, status == TrackStatus::kTracking);
    if (motion.enabled()) {
      pose.motion = motion.update(pose.fit, frame.time, frame.sequence);
      pose.smoothed = motion.smoothed();
    }
    return pose;
  }
};

Tracker::Tracker(SensorArray array, TrackerOptions options)
    : impl_(std::make_unique<Impl>(std::move(array), std::move(options))) {}
Tracker::~Tracker() = default;
Tracker::Tracker(Tracker&&) noexcept = default;
Tracker& Tracker::operator=(Tracker&&) noexcept = default;

const Pose& Tracker::update(const FieldFrame& frame) noexcept { return impl_->update(frame); }

void Tracker::reset() {
  impl_->drop();
  impl_->motion.reset();
}

const Pose& Tracker::pose() const { return impl_->pose; }
bool Tracker::tracking() const { return impl_->have_state; }
const TrackerCounters& Tracker::counters() const { return impl_->counters; }
double Tracker::chi2_per_dof_threshold(int dof) const { return impl_->thr(dof); }
DipoleFit& Tracker::fit() { return impl_->fit; }
MotionFilter& Tracker::motion_filter() { return impl_->motion; }
const MotionFilter& Tracker::motion_filter() const { return impl_->motion; }
const TrackerOptions& Tracker::options() const { return impl_->options; }
const SensorArray& Tracker::array() const { return impl_->fit.array(); }

}  // namespace magtrack
