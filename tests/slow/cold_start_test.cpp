// Tracker cold start over the working volume: 10,000 random poses, the paper's 3 + 5 array.
//
// Poses: position uniform in the default working volume (x, y in [-25, 25] mm, z in [18, 45] mm),
// moment direction uniform on the sphere with |m| = 1.6e-3 A m^2, background of 48 uT in a uniform
// random direction, white noise 0.15 uT per axis; fixed seed.
// Success, per pose: Tracker::cold_start() returns an acceptable fit (converged, chi2 within the loss
// threshold, inside the volume plus margin) AND its position error |r_fit - r_true| is at most
// max(1 mm, 5 sqrt(tr C_r)), C_r the Cramer-Rao position covariance at the truth (sqrt(tr C_r) is the
// RMS 3-D position error of an efficient estimator).
// Required (issue 3): success rate >= 99.9 %. Beyond the default volume (z > 45 mm) the Cramer-Rao sigma
// reaches 25-100 mm and failures there are of the data, not of the search: over z in [18, 60] mm the
// rate was 99.87 %, every failure at z > 47 mm.
#include <gtest/gtest.h>
#include <magtrack/cold_start.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <vector>

#include "fit_fixtures.hpp"

namespace magtrack {
namespace {

using testing::random_unit;

TEST(ColdStart, FindsTheMagnetAnywhereInTheWorkingVolume) {
  constexpr int kPoses = 10000;
  constexpr double kSigma = 0.15e-6;
  const TrackerOptions options;
  ColdStart cold(SensorArray::paper_3_plus_5(), options);
  std::mt19937_64 rng(20261213);
  std::uniform_real_distribution<double> ux(options.volume_min.x(), options.volume_max.x());
  std::uniform_real_distribution<double> uy(options.volume_min.y(), options.volume_max.y());
  std::uniform_real_distribution<double> uz(options.volume_min.z(), options.volume_max.z());
  FieldFrame frame(8);
  DipoleFitResult result, bound;
  int success = 0, not_acceptable = 0, too_far = 0, no_bound = 0;
  std::vector<double> micros;
  micros.reserve(kPoses);
  for (int i = 0; i < kPoses; ++i) {
    DipoleState truth;
    truth.num_dipoles = 1;
    truth.dipoles[0].position = Eigen::Vector3d(ux(rng), uy(rng), uz(rng));
    truth.dipoles[0].moment = 1.6e-3 * random_unit(rng);
    truth.background = 48e-6 * random_unit(rng);
    testing::noisy_frame(cold.fit(), truth, kSigma, rng, &frame);
    const auto t0 = std::chrono::steady_clock::now();
    const bool acceptable = cold.search(frame, &result);
    const auto t1 = std::chrono::steady_clock::now();
    micros.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
    double sigma = 0.0;
    if (cold.fit().cramer_rao_bound(truth, &bound)) {
      sigma = bound.dipoles[0].sigma_position.norm();
    } else {
      ++no_bound;
    }
    const double tol = std::max(1e-3, 5.0 * sigma);
    const double err = (result.dipoles[0].position - truth.dipoles[0].position).norm();
    double nearest = 1.0;
    for (const auto& s : cold.array().sensors) nearest = std::min(nearest, (s.position - truth.dipoles[0].position).norm());
    if (acceptable && err <= tol) {
      ++success;
      continue;
    }
    if (!acceptable) ++not_acceptable; else ++too_far;
    std::printf(
        "FAIL pose %d: truth r = (%.2f, %.2f, %.2f) mm, m dir (%.2f, %.2f, %.2f), nearest sensor %.2f mm; "
        "%s (%s, %d it), fit r = (%.2f, %.2f, %.2f) mm, err %.3f mm, tol %.3f mm, chi2/dof %.3f, |m| %.3g\n",
        i, truth.dipoles[0].position.x() * 1e3, truth.dipoles[0].position.y() * 1e3,
        truth.dipoles[0].position.z() * 1e3, truth.dipoles[0].moment.x() / 1.6e-3,
        truth.dipoles[0].moment.y() / 1.6e-3, truth.dipoles[0].moment.z() / 1.6e-3, nearest * 1e3,
        acceptable ? "acceptable" : "NOT acceptable", to_string(result.termination), result.iterations, result.dipoles[0].position.x() * 1e3,
        result.dipoles[0].position.y() * 1e3, result.dipoles[0].position.z() * 1e3, err * 1e3, tol * 1e3,
        result.chi2_per_dof, result.dipoles[0].moment_magnitude);
  }
  std::sort(micros.begin(), micros.end());
  const double rate = static_cast<double>(success) / kPoses;
  std::printf(
      "cold start: %d / %d poses succeeded (%.3f %%): %d not acceptable, %d acceptable but too far, %d without a "
      "bound; %zu grid points; time median %.0f us, p90 %.0f us, max %.0f us\n",
      success, kPoses, 100.0 * rate, not_acceptable, too_far, no_bound, cold.grid_points(),
      micros[micros.size() / 2], micros[micros.size() * 9 / 10], micros.back());
  EXPECT_GE(rate, 0.999);
}

}  // namespace
}  // namespace magtrack
