// StandInTracker: warm-started DipoleFit with a grid cold start, frame after frame.
//
// STAND-IN for libmagtrack's Tracker (not written yet). It does the least a tracker must:
//   * cold start (first frame, and whenever the warm fit fails): for every point of a coarse grid over the
//     working volume, the moment and background that best explain the frame are a linear least-squares
//     problem (the field is linear in m and B0 for a fixed position); the grid points with the lowest
//     linear residual are polished by the full 9-parameter fit, and the fit with the lowest chi-square wins;
//   * warm start: the previous frame's result;
//   * acceptance: converged and chi2/dof <= max_chi2_per_dof; otherwise one cold start is tried.
// When the library's Tracker exists, the tool calls it instead and this file goes away.
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <vector>

#include <magtrack/dipole_fit.hpp>
#include <magtrack/field_frame.hpp>
#include <magtrack/geometry.hpp>

namespace magtrack::cli {

struct StandInTrackerOptions {
  DipoleFitOptions fit;             // 9 parameters: one dipole, moment and background free
  double max_chi2_per_dof = 10.0;   // above this a warm fit counts as lost
  // Cold-start grid (array frame, m): x, y and z levels; the default is the working volume above the
  // paper array, z 15..60 mm above the z = 0 board, x, y within +-25 mm.
  std::vector<double> grid_x{-25e-3, -12.5e-3, 0.0, 12.5e-3, 25e-3};
  std::vector<double> grid_y{-25e-3, -12.5e-3, 0.0, 12.5e-3, 25e-3};
  std::vector<double> grid_z{15e-3, 24e-3, 33e-3, 42e-3, 51e-3, 60e-3};
  double grid_min_sensor_distance = 3e-3;  // grid points nearer than this to a sensor are skipped
  int grid_candidates = 4;                 // best linear candidates polished by the full fit
};

enum class TrackStatus : std::uint8_t {
  kConverged,     // converged, chi2/dof within the threshold
  kHighChi2,      // converged, but chi2/dof above the threshold even after a cold start
  kFitFailed,     // no start converged (see DipoleFitResult::termination)
  kNoData,        // fewer valid sensors than the fit needs
};
const char* to_string(TrackStatus s);

struct TrackStep {
  TrackStatus status = TrackStatus::kNoData;
  bool cold_start = false;  // a grid start was run for this frame
  int fits = 0;             // DipoleFit::fit calls made
  DipoleFitResult result;
};

class StandInTracker {
 public:
  StandInTracker(const SensorArray& array, StandInTrackerOptions options);

  // Fits one frame. Never throws.
  TrackStep track(const FieldFrame& frame);

  DipoleFit& fit() { return fit_; }
  const StandInTrackerOptions& options() const { return options_; }

 private:
  bool acceptable(const DipoleFitResult& r) const;
  bool better(const DipoleFitResult& a, const DipoleFitResult& b) const;
  // Best fit from the grid; false when none converged (then *best holds the lowest-chi2 attempt).
  bool cold_start(const FieldFrame& frame, DipoleFitResult* best, int* fits);

  StandInTrackerOptions options_;
  DipoleFit fit_;
  std::vector<Eigen::Vector3d> sensor_positions_;
  std::vector<Eigen::Vector3d> grid_;
  bool have_previous_ = false;
  DipoleState previous_;
  DipoleFitResult scratch_;
};

}  // namespace magtrack::cli
