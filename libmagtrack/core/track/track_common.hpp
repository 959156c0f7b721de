// What the one-magnet cold start, the Tracker and the MultiTracker share: the sensors' whitening
// weights, one frame's weighted readings, and the test a fit must pass to be accepted. Internal.
//
// Scaled units, as in the linear stage and the fits: mm, mA m^2, uT (dipole_model.hpp's constant).
#pragma once

#include <Eigen/Core>

#include <cstddef>
#include <vector>

#include "magtrack/dipole_fit.hpp"
#include "magtrack/field_frame.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/tracker.hpp"

namespace magtrack::track_detail {

inline constexpr double kMm = 1e3;     // m -> mm
inline constexpr double kMilli = 1e3;  // A m^2 -> mA m^2
inline constexpr double kMicro = 1e6;  // T -> uT

// Per sensor, s = weight / sigma^2 (1/uT^2) of the fit's noise model; 0 for an excluded sensor.
std::vector<double> sensor_weights(const SensorArray& array, const DipoleFitOptions& fit);

// One frame's readings of its valid, weighted sensors (uT), in sensor order.
struct WeightedReadings {
  std::vector<double> s;           // per sensor of the array: its weight (sensor_weights)
  std::vector<int> used;           // [0, count): indices of the sensors read this frame
  std::vector<Eigen::Vector3d> b;  // [0, count): their readings, uT
  int count = 0;

  WeightedReadings() = default;
  WeightedReadings(const SensorArray& array, const DipoleFitOptions& fit);
  // Loads `frame`; false when it cannot be fitted: the wrong size, a valid sensor not finite, or no more
  // components than `parameters`. No allocation.
  bool load(const FieldFrame& frame, int parameters);
};

// The tests a one-magnet fit passes to be accepted (TrackerOptions: the chi-square test for its dof,
// the working volume, the moment ratio), and the order of two attempts.
class FitAcceptance {
 public:
  FitAcceptance() = default;
  FitAcceptance(const TrackerOptions& options, std::size_t sensors);

  // The chi2/dof above which a fit with `dof` degrees of freedom is rejected (infinite for dof < 1).
  double threshold(int dof) const;
  // The |m| a fit should find: the known magnitude, else TrackerOptions::expected_moment (A m^2).
  double expected_magnitude() const;
  // Finished (converged, or at the iteration limit within the noise), within the threshold, one magnet,
  // |m| within the ratio, inside the grown working volume.
  bool acceptable(const DipoleFitResult& r) const;
  // a ranks above b: acceptable, then converged, then the lower chi-square.
  bool better(const DipoleFitResult& a, const DipoleFitResult& b) const;

 private:
  Eigen::Vector3d volume_min_ = Eigen::Vector3d::Zero(), volume_max_ = Eigen::Vector3d::Zero();
  double volume_margin_ = 0.0;
  double max_moment_ratio_ = 0.0;
  double expected_magnitude_ = 0.0;
  std::vector<double> threshold_;  // by dof
};

}  // namespace magtrack::track_detail
