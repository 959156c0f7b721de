// ColdStart: the one-magnet search with no prior pose, as the Tracker runs it when it has lost the track
// (or never had one), and as the MultiTracker runs it to find each further magnet.
//
// At every point of a grid over the working volume (TrackerOptions::volume_min/max, grid_spacing, and a
// finer block of near_sensor_spacing around each sensor) the field is linear in the moment and the
// background, so those are a weighted linear least-squares problem (3K x 6, solved through its normal
// equations with B0 eliminated: a 3x3 solve per point; when every sensor is valid, the geometry-only
// part is precomputed at construction and the residual of the whole grid is one matrix-vector product,
// chi2_g = c(b) - |P_g b|^2). In three stages, each run only when the one before found nothing
// acceptable:
//   a. the coarse lattice (every other level of the main grid per axis; 144 of the 2346 points of the
//      paper array's grid): from its best local minimum a descent over the main grid's face neighbours
//      (and on over a near-field block when it ends near a sensor), then per axis the vertex of the
//      parabola through log chi2 at the point reached and its neighbours, seeds one full DipoleFit (on
//      the paper array this ends > 99 % of cold starts: about 1/10 of the whole search's cost);
//   b. the main grid and the near-sensor blocks whose sensor reads a magnet near it (its reading departs
//      from the frame's mean by at least half the field of expected_moment at the block's farthest
//      point): the grid's local minima, best first, seed the full DipoleFit until one is acceptable;
//      then the best attempt continued, the next local minima, and the mirror images of the first
//      results through each sensor plane;
//   c. stage b over every block (when b left blocks out).
// Acceptable (the Tracker's test, tracker.hpp): finished, chi2/dof within the loss threshold, |m| within
// max_moment_ratio of the expected moment, inside the working volume grown by max(volume_margin, 3 sigma).
//
// Real time: search() and grid_minima() never throw and never allocate; the grid (a few MB at most) is
// built at construction. One magnet; the fit is the ColdStart's own DipoleFit (options.fit).
#pragma once

#include "magtrack/export.hpp"

#include <cstddef>
#include <memory>

#include "magtrack/dipole_fit.hpp"
#include "magtrack/field_frame.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/tracker.hpp"

namespace magtrack {

class MAGTRACK_EXPORT ColdStart {
 public:
  // Uses the working volume, the grid, the acceptance and the fit fields of `options` (its motion and
  // prediction fields are the Tracker's). Throws magtrack::Error when the options are invalid for the
  // array (or the array is).
  ColdStart(SensorArray array, const TrackerOptions& options);
  ~ColdStart();
  ColdStart(ColdStart&&) noexcept;
  ColdStart& operator=(ColdStart&&) noexcept;

  // Searches `frame` for the magnet: the best attempt in *best (termination kInvalidInput and no
  // dipole, and false, for a frame that cannot be fitted or whose grid gives no seed); true when it is
  // acceptable. Adds the full fits run to *fits when given.
  bool search(const FieldFrame& frame, DipoleFitResult* best, int* fits = nullptr) noexcept;
  // The grid stage alone: the best (lowest chi-square) local minima of the linear stage on `frame` over
  // every block, at most `max_count`, best first, as seeds (position, the linear stage's moment scaled
  // to the expected magnitude, background). Returns how many; 0 for a frame that cannot be fitted.
  int grid_minima(const FieldFrame& frame, int max_count, DipoleState* seeds) noexcept;

  // The acceptance test of search(), for any one-magnet fit on this array.
  bool acceptable(const DipoleFitResult& fit) const;
  // The chi2/dof above which a fit with `dof` degrees of freedom is rejected.
  double chi2_per_dof_threshold(int dof) const;
  std::size_t grid_points() const;  // usable grid points (not too near a sensor)

  DipoleFit& fit();  // the fit that refines the seeds (options.fit)
  const SensorArray& array() const;
  const TrackerOptions& options() const;

 private:
  struct MAGTRACK_HIDDEN Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace magtrack
