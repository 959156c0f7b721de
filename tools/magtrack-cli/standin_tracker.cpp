#include "standin_tracker.hpp"

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include <magtrack/dipole_model.hpp>

namespace magtrack::cli {

const char* to_string(TrackStatus s) {
  switch (s) {
    case TrackStatus::kConverged: return "converged";
    case TrackStatus::kHighChi2: return "high_chi2";
    case TrackStatus::kFitFailed: return "fit_failed";
    case TrackStatus::kNoData: return "no_data";
  }
  return "unknown";
}

StandInTracker::StandInTracker(const SensorArray& array, StandInTrackerOptions options)
    : options_(std::move(options)), fit_(array, options_.fit) {
  for (const SensorPlacement& s : array.sensors) sensor_positions_.push_back(s.position);
  for (double z : options_.grid_z)
    for (double y : options_.grid_y)
      for (double x : options_.grid_x) {
        const Eigen::Vector3d p(x, y, z);
        bool near = false;
        for (const Eigen::Vector3d& s : sensor_positions_)
          if ((s - p).norm() < options_.grid_min_sensor_distance) near = true;
        if (!near) grid_.push_back(p);
      }
}

// a is better than b: acceptable beats converged beats neither; then the lower chi-square.
bool StandInTracker::better(const DipoleFitResult& a, const DipoleFitResult& b) const {
  const int ra = acceptable(a) ? 2 : (a.ok() ? 1 : 0);
  const int rb = acceptable(b) ? 2 : (b.ok() ? 1 : 0);
  if (ra != rb) return ra > rb;
  return a.chi2 < b.chi2;
}

bool StandInTracker::acceptable(const DipoleFitResult& r) const {
  return r.ok() && r.chi2_per_dof <= options_.max_chi2_per_dof;
}

bool StandInTracker::cold_start(const FieldFrame& frame, DipoleFitResult* best, int* fits) {
  // Linear stage: at each grid point, B_k = D_k m + B0 (D_k = dB/dm at sensor k) is linear in (m, B0).
  std::vector<Eigen::Index> rows;
  for (std::size_t k = 0; k < frame.size(); ++k)
    if (frame.valid[k] != 0) rows.push_back(static_cast<Eigen::Index>(k));
  const Eigen::Index n = static_cast<Eigen::Index>(rows.size()) * 3;
  Eigen::MatrixXd a(n, 6);
  Eigen::VectorXd b(n);
  struct Candidate {
    double residual;
    DipoleState start;
  };
  std::vector<Candidate> candidates;
  candidates.reserve(grid_.size());
  for (const Eigen::Vector3d& p : grid_) {
    Dipole probe;
    probe.position = p;
    for (std::size_t r = 0; r < rows.size(); ++r) {
      const auto k = static_cast<std::size_t>(rows[r]);
      const DipoleFieldJacobian j = dipole_field_jacobian(sensor_positions_[k], probe);
      const auto row = static_cast<Eigen::Index>(3 * r);
      a.block<3, 3>(row, 0) = j.d_moment * 1e-3;  // unknowns in mA m^2 and uT: comparable columns
      a.block<3, 3>(row, 3) = Eigen::Matrix3d::Identity() * 1e-6;  // B0 in uT
      b.segment<3>(row) = frame.field.col(rows[r]);
    }
    const Eigen::VectorXd x = a.colPivHouseholderQr().solve(b);
    if (!x.allFinite()) continue;
    Candidate c;
    c.residual = (a * x - b).squaredNorm();
    c.start.num_dipoles = 1;
    c.start.dipoles[0].position = p;
    c.start.dipoles[0].moment = x.head<3>() * 1e-3;
    c.start.background = x.tail<3>() * 1e-6;
    if (c.start.dipoles[0].moment.norm() == 0.0) continue;
    candidates.push_back(c);
  }
  const std::size_t keep = std::min(candidates.size(), static_cast<std::size_t>(std::max(1, options_.grid_candidates)));
  std::partial_sort(candidates.begin(), candidates.begin() + static_cast<std::ptrdiff_t>(keep), candidates.end(),
                    [](const Candidate& l, const Candidate& r) { return l.residual < r.residual; });
  bool have = false;
  for (std::size_t i = 0; i < keep; ++i) {
    fit_.fit(frame, candidates[i].start, &scratch_);
    ++*fits;
    if (!have || better(scratch_, *best)) {
      *best = scratch_;
      have = true;
    }
  }
  const bool converged = have && best->ok();
  return converged;
}

TrackStep StandInTracker::track(const FieldFrame& frame) {
  TrackStep step;
  std::size_t valid = 0;
  for (auto v : frame.valid) valid += v != 0 ? 1u : 0u;
  if (static_cast<int>(3 * valid) <= options_.fit.num_parameters()) {
    step.status = TrackStatus::kNoData;
    step.result = DipoleFitResult{};
    have_previous_ = false;
    return step;
  }
  bool done = false;
  if (have_previous_) {
    fit_.fit(frame, previous_, &step.result);
    ++step.fits;
    done = acceptable(step.result);
  }
  if (!done) {
    const bool warm = step.fits > 0;
    step.cold_start = true;
    DipoleFitResult cold;
    cold_start(frame, &cold, &step.fits);
    if (!warm || better(cold, step.result)) step.result = cold;
  }
  if (step.result.ok()) {
    step.status = acceptable(step.result) ? TrackStatus::kConverged : TrackStatus::kHighChi2;
    previous_ = step.result.state();
    have_previous_ = true;
  } else {
    step.status = TrackStatus::kFitFailed;
    have_previous_ = false;
  }
  return step;
}

}  // namespace magtrack::cli
