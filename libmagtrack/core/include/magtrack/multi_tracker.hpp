// MultiTracker: up to kMaxDipoles magnets followed frame after frame and told apart, with a magnet count
// that may change (magnets entering and leaving the working volume).
//
// Objective: per frame, the smallest magnet model (0..max_magnets point dipoles plus the uniform
// background, DipoleFit's joint least squares) that explains the frame, and each of its magnets under
// the same identity as in the frames before.
//
// Per frame (update()):
//   1. Frame check (as Tracker): wrong size or a non-finite valid sensor: kInvalidFrame, tracks kept.
//   2. Background only: when the uniform field alone passes the chi-square test, every magnet is absent.
//   3. Warm start: the joint fit of the n tracked magnets from their predicted positions (constant
//      velocity from each magnet's last two good poses; a failed predicted fit is retried from the last
//      poses). Accepted (see "Model test") : every magnet kTracking.
//      - When the chi-square passes but one magnet fails its own tests (outside the volume) or is weak
//        (its moment not significant: it has left), the model without it is fitted warm; accepted: that
//        magnet is kMagnetAbsent. A weak magnet the smaller model cannot do without stays.
//      - When the chi-square fails and n < max_magnets, one more magnet is looked for (step 4, from the
//        warm fit); accepted: the new magnet is kReacquired.
//   4. Cold start (no prior, or nothing above accepted), strongest first: the one-magnet cold start
//      (ColdStart: a grid search and DipoleFit refinements) finds the first magnet; each next
//      one is sought on the frame minus the field of those found so far: joint fits seeded by the best
//      local minima of the one-magnet grid there (ColdStart::grid_minima), then by the one-magnet cold
//      start there, then (for the second) by pairs of the whole frame's grid minima, then one round of
//      re-finding each magnet against the frame minus the others. Magnets are added until the model
//      passes the test or max_magnets are in it.
//   5. Identities: the fitted magnets are matched to the identities (slots) by the assignment that
//      minimises sum |p - p_pred|^2 / match_position_scale^2 + |u - u_last|^2 / match_direction_scale^2
//      (p_pred: the slot's predicted position, u: the unit moment direction), over all assignments (at
//      most 4! of them); at a close pass of two magnets the moment directions keep them apart. A slot that
//      never held a magnet costs free_slot_cost, so a magnet coming back takes its old slot when it is
//      near its last pose.
//
// Model test (model selection): a model of n magnets is accepted when its fit finished, its chi2/dof is
// within the Tracker's loss threshold for its dof (the chi-square test), and every magnet in it lies in
// the working volume (plus margin), has |m| within [min_moment, max_moment_ratio * expected] and is
// significant: the Wald statistic of its moment against zero, sqrt(m^T C_mm^-1 m) (C_mm: its block of
// the fit's covariance, the Cramer-Rao bound at the estimate), is at least `significance`. Magnets are
// added only while the smaller model fails the chi-square test, so a missing magnet is never fitted to
// the noise; an insignificant magnet is dropped when the model without it passes.
//
// Limits: the point-dipole model; two magnets closer than about the position bound cannot be told
// apart (the fit sees one); the cold start's success depends on the weaker magnet showing above the
// stronger one's fit residual. More magnets need more sensors: 6 n + 3 parameters for 3 K components.
//
// Real time: update() never throws and, after construction, never allocates (one DipoleFit per magnet
// count, the single-magnet Tracker for the cold start and every buffer are preallocated).
#pragma once

#include "magtrack/export.hpp"
#include "magtrack/types.hpp"

#include <array>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>

#include "magtrack/dipole_fit.hpp"
#include "magtrack/field_frame.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/tracker.hpp"

namespace magtrack {

struct MAGTRACK_EXPORT MultiTrackerOptions {
  // Working volume, grid, thresholds and the noise model (tracker.fit); tracker.fit.num_dipoles must
  // be 1 (the count is the tracker's to choose). tracker.predict_velocity is ignored: MultiTracker
  // always predicts (it needs the prediction to keep identities at close passes).
  TrackerOptions tracker;
  int max_magnets = 2;  // 1..kMaxDipoles
  // A magnet's moment must stand this many sigmas above zero (the Wald statistic, see the header
  // comment). 0: no test.
  double significance = 5.0;
  // Identity matching scales (see the header comment): m and unit-vector distance.
  double match_position_scale = 3e-3;
  double match_direction_scale = 0.5;
  double free_slot_cost = 9.0;

  bool IsValid(std::size_t sensors, std::string* error = nullptr) const;
};

// One identity's outcome in a frame.
struct MAGTRACK_EXPORT MagnetTrack {
  // kTracking (warm), kReacquired (found again this frame), kMagnetAbsent (not in the accepted model),
  // kLost (no model accepted this frame), kInvalidFrame.
  TrackStatus status = TrackStatus::kInvalidFrame;
  int dipole = -1;          // its index in MultiPose::fit.dipoles, -1 when not in the accepted model
  DipoleEstimate estimate;  // the fit's estimate when dipole >= 0 (with the fit's joint sigmas)
  std::uint64_t frames = 0;  // consecutive frames it has been in the accepted model (this one included)

  bool ok() const { return status == TrackStatus::kTracking || status == TrackStatus::kReacquired; }
};

struct MAGTRACK_EXPORT MultiPose {
  // kTracking: a model was accepted warm; kReacquired: after a cold start or with a magnet added;
  // kMagnetAbsent: the background alone explains the frame; kLost: no model accepted; kInvalidFrame.
  TrackStatus status = TrackStatus::kInvalidFrame;
  std::uint64_t sequence = 0;
  double time = 0.0;
  int num_magnets = 0;  // magnets in the accepted model
  // Per identity (0 .. max_magnets - 1).
  std::array<MagnetTrack, kMaxDipoles> magnets{};
  // The accepted fit (num_dipoles = num_magnets; the background-only model when num_magnets = 0), or the
  // best failed attempt (kLost).
  DipoleFitResult fit;
  bool cold_start = false;
  int fits = 0;  // DipoleFit::fit calls this frame (the cold start's included)
  double background_only_chi2_per_dof = std::numeric_limits<double>::quiet_NaN();

  bool ok() const { return status == TrackStatus::kTracking || status == TrackStatus::kReacquired; }
};

struct MAGTRACK_EXPORT MultiTrackerCounters {
  std::uint64_t frames = 0;
  std::uint64_t tracked = 0;       // frames kTracking
  std::uint64_t reacquired = 0;    // frames kReacquired
  std::uint64_t cold_starts = 0;
  std::uint64_t losses = 0;        // frames kLost
  std::uint64_t absent = 0;        // frames kMagnetAbsent
  std::uint64_t invalid = 0;
  std::uint64_t magnets_added = 0;    // a magnet joined the model (cold start or warm addition)
  std::uint64_t magnets_dropped = 0;  // a magnet left the model while others stayed
};

class MAGTRACK_EXPORT MultiTracker {
 public:
  // Throws magtrack::Error when the options are invalid for the array.
  MultiTracker(SensorArray array, MultiTrackerOptions options);
  ~MultiTracker();
  MultiTracker(MultiTracker&&) noexcept;
  MultiTracker& operator=(MultiTracker&&) noexcept;

  // Processes one frame; the reference stays valid until the next update(). No throw, no allocation.
  const MultiPose& update(const FieldFrame& frame) noexcept;
  // Forgets every track (identities included): the next frame cold starts.
  void reset();
  // The cold start alone on `frame`, no state change: the model found (result->num_dipoles magnets)
  // and whether it passed the model test.
  bool cold_start(const FieldFrame& frame, DipoleFitResult* result);

  const MultiPose& pose() const;
  const MultiTrackerCounters& counters() const;
  // The joint fit of n magnets (1 <= n <= max_magnets): its Cramer-Rao bound, predict().
  DipoleFit& fit(int n);
  const MultiTrackerOptions& options() const;
  const SensorArray& array() const;
  double chi2_per_dof_threshold(int dof) const;

 private:
  struct MAGTRACK_HIDDEN Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace magtrack
