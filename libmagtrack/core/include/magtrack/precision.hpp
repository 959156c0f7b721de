// Precision planning: where does an array track well? The Cramer-Rao bound of the dipole fit
// (DipoleFit::cramer_rao_bound) over a grid of magnet positions, plus the paper's Section 4 rule of thumb.
//
// At every grid point and for every moment direction of the options, the bound is evaluated at the truth
// (the magnet there with moment moment_magnitude * direction, background `background`, white noise
// noise_sigma per axis on every sensor) for the chosen parameter model (9: free moment and background; 8
// and 7: the reduced variants with |m| and/or |B0| known). The sign of a direction does not matter (the
// Fisher information is even in m), so the 3 axes and the 4 body diagonals cover the sphere coarsely.
// Per point the map reports the worst case (largest sigma) and the median over the directions.
//
// Rule of thumb (paper Section 4): good operating conditions are those in which the dipole field on the
// sensors lies between 1/10 and 10 times the ambient field, on at least enough sensors to give as many
// field components as the fit has parameters. Per point and direction: the largest and the median over
// sensors of |B_dipole(r_k)| / |B0|, and how many sensors are in [1/10, 10]; the verdict is kOk when
// 3 * (sensors in range) >= parameters, otherwise kTooFar (most out-of-range sensors see less than 1/10)
// or kTooNear (most see more than 10 times the ambient). With B0 = 0 every ratio is infinite.
//
// Everything SI (m, A m^2, T). Not real-time: allocates freely.
#pragma once

#include "magtrack/export.hpp"

#include <Eigen/Core>

#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "magtrack/dipole_fit.hpp"
#include "magtrack/geometry.hpp"

namespace magtrack {

// Evenly spaced levels min, min + step, ... up to max (inclusive, with a 1e-9 relative tolerance).
// min == max gives one level.
struct MAGTRACK_EXPORT GridAxis {
  double min = 0.0;   // m
  double max = 0.0;   // m
  double step = 1e-3;  // m, > 0
  std::vector<double> values() const;
  std::size_t count() const;
};

struct MAGTRACK_EXPORT PrecisionMapOptions {
  // The box of magnet positions (array frame). Default: the Tracker's working volume above the paper array.
  GridAxis x{-25e-3, 25e-3, 5e-3};
  GridAxis y{-25e-3, 25e-3, 5e-3};
  GridAxis z{18e-3, 45e-3, 3e-3};

  double moment_magnitude;                     // A m^2; default sim::default_magnet_moment()
  std::vector<Eigen::Vector3d> moment_directions;  // need not be unit; default_directions()
  Eigen::Vector3d background;                  // T, array frame; default sim::kDefaultEarthField
  double noise_sigma;                          // T per axis; default sim::kDefaultNoiseSigma

  // Parameter model: 9 = kFree / kFree, 8 = kKnownMagnitude / kFree, 7 = kKnownMagnitude / kKnownMagnitude.
  // (kFixed background is accepted too: 6 or 5 parameters.) The magnitudes come from moment_magnitude and
  // |background|.
  MomentModel moment_model = MomentModel::kFree;
  BackgroundModel background_model = BackgroundModel::kFree;

  // Points nearer than this to a sensor are not evaluated (status kTooClose): the point-dipole model does
  // not hold there and the chips are in the way.
  double min_sensor_distance = 1.5e-3;  // m

  // Largest grid (points) accepted.
  std::size_t max_points = 2'000'000;

  PrecisionMapOptions();

  // The 3 axes and the 4 body diagonals (unit vectors).
  static std::vector<Eigen::Vector3d> default_directions();
  // Sets moment_model / background_model for 9, 8 or 7 parameters; false (unchanged) for other counts.
  bool set_parameters(int parameters);
  int num_parameters() const;
  // The DipoleFitOptions the bound is computed with (one dipole, the magnitudes and noise above).
  DipoleFitOptions fit_options() const;

  // True when usable (array-independent checks); otherwise *error says why.
  bool IsValid(std::string* error = nullptr) const;
};

// Cramer-Rao 1-sigma figures at one point for one moment direction, or combined over directions.
struct MAGTRACK_EXPORT PrecisionFigures {
  static constexpr double kInf = std::numeric_limits<double>::infinity();
  double position = kInf;                                  // m, sqrt(trace) of the position covariance
  Eigen::Vector3d position_axis = Eigen::Vector3d::Constant(kInf);  // m, per axis
  double moment_relative = kInf;                           // sigma(|m|) / |m| (0 when |m| is known)
  double background = kInf;                                // T, sqrt(trace) of the B0 covariance (0 when fixed)
};

enum class RuleVerdict : std::uint8_t { kOk, kTooFar, kTooNear };
MAGTRACK_EXPORT const char* to_string(RuleVerdict v);  // "ok", "too_far", "too_near"

// Paper Section 4 figures: |B_dipole(r_k)| / |B0| over the sensors.
struct MAGTRACK_EXPORT RuleFigures {
  double ratio_max = 0.0;     // largest over sensors
  double ratio_median = 0.0;  // median over sensors
  int sensors_in_range = 0;   // sensors with ratio in [1/10, 10]
  int sensors_below = 0;      // ratio < 1/10
  int sensors_above = 0;      // ratio > 10
  RuleVerdict verdict = RuleVerdict::kTooFar;
};

enum class PointStatus : std::uint8_t {
  kOk,        // the bound exists for every direction
  kSingular,  // the information matrix is singular for at least one direction (worst case infinite)
  kTooClose,  // nearer than min_sensor_distance to a sensor: not evaluated (figures infinite)
};
MAGTRACK_EXPORT const char* to_string(PointStatus s);  // "ok", "singular", "too_close"

struct MAGTRACK_EXPORT PrecisionPoint {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // m
  PointStatus status = PointStatus::kTooClose;
  double nearest_sensor = 0.0;  // m, distance to the nearest sensor

  // Per moment direction (same order as the options' directions); empty when kTooClose.
  std::vector<PrecisionFigures> per_direction;
  std::vector<RuleFigures> rule_per_direction;

  PrecisionFigures worst;   // each figure's maximum over the directions
  PrecisionFigures median;  // each figure's median over the directions (upper median for an even count)
  int worst_direction = -1;  // index of the direction with the largest position sigma
  // The direction with the fewest sensors in range (ties: the lowest median ratio), and the medians.
  RuleFigures rule_worst;
  RuleFigures rule_median;  // ratio_max, ratio_median, counts: medians over directions; verdict from those
};

struct MAGTRACK_EXPORT PrecisionMap {
  PrecisionMapOptions options;
  std::vector<double> xs, ys, zs;  // the grid levels, m
  std::vector<PrecisionPoint> points;  // x fastest, then y, then z

  const PrecisionPoint& at(std::size_t ix, std::size_t iy, std::size_t iz) const {
    return points[ix + xs.size() * (iy + ys.size() * iz)];
  }
};

// Throws magtrack::Error when the options are invalid, the array is invalid, or the array has fewer
// field components than the model has parameters.
MAGTRACK_EXPORT PrecisionMap precision_map(const SensorArray& array, const PrecisionMapOptions& options);

// The rule figures of one magnet (position, moment) against background `b0` on `array`'s sensors, for a
// model with `parameters` parameters.
MAGTRACK_EXPORT RuleFigures rule_of_thumb(const SensorArray& array, const Eigen::Vector3d& position, const Eigen::Vector3d& moment,
                          const Eigen::Vector3d& b0, int parameters);

}  // namespace magtrack
