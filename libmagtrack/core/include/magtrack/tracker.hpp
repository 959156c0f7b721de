// Tracker: one magnet followed frame after frame by one DipoleFit, with a grid cold start.
//
// Per frame (update()):
//   1. Frame check: size must match the array, every valid sensor finite, enough valid components for
//      the fit; otherwise kInvalidFrame (the track, if any, is kept for the next frame).
//   2. Magnet-absent test: the background-only model (a uniform field, fitted to all valid sensors by
//      weighted least squares) is tried first; when it explains the frame (chi2 within the threshold for
//      its dof) there is no magnet signal to fit: kMagnetAbsent, and the track is dropped.
//   3. Warm start from the last good state (optionally with the position extrapolated at constant
//      velocity from the last two good poses, or from the motion filter's prediction: TrackerOptions::motion). Accepted when the fit converged, chi2/dof is within the
//      threshold, the position lies inside the working volume (plus volume_margin) and
//      |m| >= min_moment: kTracking.
//   4. Otherwise the cold start (cold_start.hpp): a grid search of the working volume for the linear
//      stage's minima, which seed the full DipoleFit. Acceptable (the same test as the warm start's):
//      kReacquired; otherwise kLost.
//
// Loss threshold: chi2 <= q(1 - p, dof), the chi-square quantile with tail probability p
// (loss_tail_probability, default 1e-4) for the fit's dof, from the Wilson-Hilferty approximation
// (within ~1 % of the exact quantile for dof >= 3). max_chi2_per_dof > 0 replaces it by a fixed value.
// The threshold assumes the noise model of TrackerOptions::fit is right; on real data with model error,
// set max_chi2_per_dof.
//
// Real time: update() never throws and, after construction, never allocates (the grid, the candidate
// list and every result are preallocated; DipoleFit::fit is allocation-free for the 9, 8 and 7 parameter
// models). One dipole only.
#pragma once

#include "magtrack/export.hpp"
#include "magtrack/types.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <limits>
#include <memory>
#include <string>

#include "magtrack/dipole_fit.hpp"
#include "magtrack/field_frame.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/motion_filter.hpp"

namespace magtrack {

struct MAGTRACK_EXPORT TrackerOptions {
  DipoleFitOptions fit;  // num_dipoles must be 1

  // Cold-start working volume: axis-aligned box, array frame, m. The default is the space above the
  // paper array (sensors at z = 0 and z = 16 mm, magnet on the +z side), from 2 mm above the upper
  // board's sensor plane (its chips are 1 mm tall; the magnet cannot be inside them) up to z = 45 mm,
  // where the default magnet's field on the nearest sensors falls to about 1/10 of a 48 uT background,
  // the paper's (Section 4) limit of good operation; beyond it the Cramer-Rao sigma exceeds centimetres.
  Eigen::Vector3d volume_min = Eigen::Vector3d(-25e-3, -25e-3, 18e-3);
  Eigen::Vector3d volume_max = Eigen::Vector3d(25e-3, 25e-3, 45e-3);
  // An accepted fit (warm or cold) must lie inside the working volume grown, per axis, by
  // max(volume_margin, 3 sigma) (sigma: the fit's own position uncertainty); a fit outside it is a wrong
  // minimum (typically far away with a too large |m|) and counts as failed.
  double volume_margin = 5e-3;
  // Grid pitch (m): each axis gets round(extent / pitch) + 1 evenly spaced levels, ends included.
  double grid_spacing = 5e-3;
  // Finer grid blocks (pitch near_sensor_spacing) in the cube of +-near_sensor_radius around every
  // sensor, clipped to the volume: near a sensor the coarse grid misses the narrow basin. 0: none.
  // Searched when the sensor's reading says the magnet may be near (see the header comment), or when
  // the rest of the search fails.
  double near_sensor_radius = 6e-3;
  double near_sensor_spacing = 1.5e-3;
  // Grid points nearer than this to a sensor are not used as seeds (m).
  double grid_min_sensor_distance = 1.5e-3;
  // How many of the grid's best local minima are refined by the full fit (stage b's first round, best
  // first, stopping at the first acceptable fit).
  int cold_start_candidates = 4;
  // |m| of the cold-start seeds (A m^2): the linear solve's moment direction scaled to this; 0: the
  // linear solve's moment as it is. With MomentModel::kKnownMagnitude the fit's magnitude is used.
  double expected_moment = 1.6e-3;

  // An accepted fit must have |m| <= max_moment_ratio * expected |m| (expected_moment, or the fit's known
  // magnitude); far-away wrong minima come with a much too large moment. 0 (or expected_moment 0): off.
  double max_moment_ratio = 10.0;

  // Loss of track: see the header comment.
  double loss_tail_probability = 1e-4;
  double max_chi2_per_dof = 0.0;  // > 0: fixed threshold instead of the chi-square quantile

  // Magnet absent: the background-only model passes the same chi-square test (for its dof), or the
  // accepted fit's |m| is below min_moment (A m^2).
  double min_moment = 1e-5;

  // Constant-velocity prediction: warm start from the position extrapolated from the last two good
  // poses (by frame time, or by sequence number when times do not increase). A failed predicted fit is
  // retried from the unpredicted last state before a cold start.
  bool predict_velocity = false;

  // Motion filter (motion_filter.hpp): with a model, every accepted fit feeds a Kalman filter whose
  // estimate is Pose::motion (and, with motion.smoother_lag > 0, Pose::smoothed), and whose prediction
  // replaces the last pose as the warm start (predict_velocity is then unused). A failed predicted fit
  // is retried from the last fit before a cold start, as with predict_velocity.
  MotionFilterOptions motion;

  // Tracker-specific fields and the array-independent parts of `fit`; *error says what is wrong.
  bool IsValid(std::string* error = nullptr) const;
  // Everything, for an array of `sensors` sensors.
  bool IsValid(std::size_t sensors, std::string* error = nullptr) const;
};


struct MAGTRACK_EXPORT Pose {
  TrackStatus status = TrackStatus::kInvalidFrame;
  std::uint64_t sequence = 0;  // of the frame
  double time = 0.0;           // of the frame, s
  // The accepted fit (kTracking, kReacquired), the best failed attempt (kLost), the background-only
  // model (kMagnetAbsent from that test: num_dipoles 0, background and chi2 filled) or empty.
  DipoleFitResult fit;
  bool cold_start = false;  // a cold start was run for this frame
  bool predicted = false;   // the warm start used the constant-velocity prediction
  int fits = 0;             // DipoleFit::fit calls for this frame
  // The background-only model's chi2/dof for this frame (NaN for invalid frames).
  double background_only_chi2_per_dof = std::numeric_limits<double>::quiet_NaN();
  // With a motion filter (TrackerOptions::motion): its estimate for this frame (invalid when the frame
  // has no accepted fit), and the smoother's final estimate of the frame smoother_lag frames earlier.
  MotionEstimate motion;
  MotionEstimate smoothed;

  bool ok() const { return status == TrackStatus::kTracking || status == TrackStatus::kReacquired; }
};

struct MAGTRACK_EXPORT TrackerCounters {
  std::uint64_t frames = 0;         // update() calls
  std::uint64_t warm_fits = 0;      // frames where a warm fit was tried
  std::uint64_t tracked = 0;        // kTracking
  std::uint64_t cold_starts = 0;    // frames where the cold start ran
  std::uint64_t reacquired = 0;     // kReacquired
  std::uint64_t losses = 0;         // kLost
  std::uint64_t absent = 0;         // kMagnetAbsent
  std::uint64_t invalid = 0;        // kInvalidFrame
};

class MAGTRACK_EXPORT Tracker {
 public:
  // Throws magtrack::Error when the options are invalid for the array (or the array is).
  Tracker(SensorArray array, TrackerOptions options);
  ~Tracker();
  Tracker(Tracker&&) noexcept;
  Tracker& operator=(Tracker&&) noexcept;

  // Processes one frame; the returned reference stays valid until the next update(). No throw, no
  // allocation.
  const Pose& update(const FieldFrame& frame) noexcept;

  // Forgets the track: the next frame cold starts. Counters are kept.
  void reset();

  const Pose& pose() const;  // the last update()'s result
  bool tracking() const;     // a good state exists to warm start from
  const TrackerCounters& counters() const;
  // The chi2/dof above which a fit with `dof` degrees of freedom is rejected.
  double chi2_per_dof_threshold(int dof) const;

  DipoleFit& fit();
  // The motion filter (disabled unless TrackerOptions::motion has a model); at the end of a recording
  // its finish() hands out the smoother's last estimates.
  MotionFilter& motion_filter();
  const MotionFilter& motion_filter() const;
  const TrackerOptions& options() const;
  const SensorArray& array() const;

 private:
  struct MAGTRACK_HIDDEN Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace magtrack
