#include "track/track_common.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "base/stats.hpp"

namespace magtrack::track_detail {

std::vector<double> sensor_weights(const SensorArray& array, const DipoleFitOptions& fit) {
  std::vector<double> s;
  s.reserve(array.size());
  for (std::size_t i = 0; i < array.size(); ++i) {
    const double sigma = (fit.sensor_noise_sigma.empty() ? fit.noise_sigma : fit.sensor_noise_sigma[i]) * kMicro;
    double w = (fit.sensor_weight.empty() ? 1.0 : fit.sensor_weight[i]) / (sigma * sigma);
    for (int id : fit.excluded_sensor_ids)
      if (id == array.sensors[i].id) w = 0.0;
    s.push_back(w);
  }
  return s;
}

WeightedReadings::WeightedReadings(const SensorArray& array, const DipoleFitOptions& fit)
    : s(sensor_weights(array, fit)), used(array.size(), 0), b(array.size(), Eigen::Vector3d::Zero()) {}

bool WeightedReadings::load(const FieldFrame& frame, int parameters) {
  count = 0;
  const std::size_t k = s.size();
  if (frame.valid.size() != k || static_cast<std::size_t>(frame.field.cols()) != k || frame.field.rows() != 3)
    return false;
  for (std::size_t i = 0; i < k; ++i) {
    if (frame.valid[i] == 0) continue;
    const auto col = frame.field.col(static_cast<Eigen::Index>(i));
    if (!col.allFinite()) return false;
    if (s[i] <= 0.0) continue;
    b[static_cast<std::size_t>(count)] = col * kMicro;
    used[static_cast<std::size_t>(count)] = static_cast<int>(i);
    ++count;
  }
  return 3 * count > parameters;
}

FitAcceptance::FitAcceptance(const TrackerOptions& options, std::size_t sensors)
    : volume_min_(options.volume_min),
      volume_max_(options.volume_max),
      volume_margin_(options.volume_margin),
      max_moment_ratio_(options.max_moment_ratio),
      expected_magnitude_(options.fit.moment_model == MomentModel::kKnownMagnitude ? options.fit.moment_magnitude
                                                                                  : options.expected_moment) {
  if (options.max_chi2_per_dof > 0) {
    threshold_.assign(3 * sensors + 1, options.max_chi2_per_dof);
    threshold_[0] = std::numeric_limits<double>::infinity();
  } else {
    threshold_ = stats::chi2_per_dof_thresholds(3 * sensors, options.loss_tail_probability);
  }
}

double FitAcceptance::threshold(int dof) const {
  if (dof < 1 || threshold_.empty()) return std::numeric_limits<double>::infinity();
  return threshold_[std::min(static_cast<std::size_t>(dof), threshold_.size() - 1)];
}

double FitAcceptance::expected_magnitude() const { return expected_magnitude_; }

bool FitAcceptance::acceptable(const DipoleFitResult& r) const {
  // A fit that ran out of iterations but explains the frame to within the noise (chi-square test) is
  // as good as a converged one: near a sensor the last digits converge slowly, not the estimate.
  const bool finished = r.ok() || r.termination == FitTermination::kHitIterationLimit;
  if (!(finished && r.chi2_per_dof <= threshold(r.dof) && std::isfinite(r.chi2) && r.num_dipoles == 1)) return false;
  const Eigen::Vector3d& p = r.dipoles[0].position;
  if (max_moment_ratio_ > 0 && expected_magnitude_ > 0 &&
      r.dipoles[0].moment_magnitude > max_moment_ratio_ * expected_magnitude_)
    return false;
  for (int a = 0; a < 3; ++a) {
    const double sig = r.dipoles[0].sigma_position[a];
    const double g = std::max(volume_margin_, std::isfinite(sig) ? 3.0 * sig : 0.0);
    if (p[a] < volume_min_[a] - g || p[a] > volume_max_[a] + g) return false;
  }
  return true;
}

bool FitAcceptance::better(const DipoleFitResult& a, const DipoleFitResult& b) const {
  const int ra = acceptable(a) ? 2 : (a.ok() ? 1 : 0);
  const int rb = acceptable(b) ? 2 : (b.ok() ? 1 : 0);
  if (ra != rb) return ra > rb;
  return a.chi2 < b.chi2;
}

}  // namespace magtrack::track_detail
