// MultiTracker cold start over the working volume: 2,000 random two-magnet poses, two 4 x 4 boards at
// 15 mm pitch, 16 mm apart (SensorArray::grid(4, 4, 15 mm, 0, 2), the two-magnets scene's array).
//
// Poses: both positions uniform in the default working volume (x, y in [-25, 25] mm, z in [18, 45] mm),
// at least 10 mm apart (closer, two 2 mm magnets pull together, and the joint bound grows without limit
// as they approach: at 10 mm it is ~10x the bound of one magnet alone); moment directions uniform on the
// sphere, |m| = 1.6e-3 A m^2; background of 48 uT in a uniform random direction; white noise 0.15 uT
// per axis; fixed seed.
// Success, per pose: MultiTracker::cold_start() returns a model of two magnets that passes its model
// test AND each truth magnet has a fitted magnet within max(1 mm, 5 sqrt(tr C_r)) of it (C_r: its
// position block of the joint Cramer-Rao covariance at the truth). Required (issue 16): >= 99 %.
#include <gtest/gtest.h>
#include <magtrack/multi_tracker.hpp>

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

TEST(MultiColdStart, FindsBothMagnetsAnywhereInTheWorkingVolume) {
  constexpr int kPoses = 2000;
  constexpr double kSigma = 0.15e-6;
  MultiTrackerOptions options;
  options.max_magnets = 2;
  MultiTracker tracker(SensorArray::grid(4, 4, 15e-3, 0.0, 2), options);
  const TrackerOptions& t = options.tracker;
  std::mt19937_64 rng(20261220);
  std::uniform_real_distribution<double> ux(t.volume_min.x(), t.volume_max.x());
  std::uniform_real_distribution<double> uy(t.volume_min.y(), t.volume_max.y());
  std::uniform_real_distribution<double> uz(t.volume_min.z(), t.volume_max.z());
  FieldFrame frame(32);
  DipoleFitResult result, bound;
  int success = 0, not_accepted = 0, wrong_count = 0, too_far = 0;
  std::vector<double> micros;
  for (int i = 0; i < kPoses; ++i) {
    DipoleState truth;
    truth.num_dipoles = 2;
    do {
      for (auto& d : truth.dipoles) d.position = Eigen::Vector3d(ux(rng), uy(rng), uz(rng));
    } while ((truth.dipoles[0].position - truth.dipoles[1].position).norm() < 10e-3);
    for (int j = 0; j < 2; ++j) truth.dipoles[static_cast<std::size_t>(j)].moment = 1.6e-3 * random_unit(rng);
    truth.background = 48e-6 * random_unit(rng);
    testing::noisy_frame(tracker.fit(2), truth, kSigma, rng, &frame);
    const auto t0 = std::chrono::steady_clock::now();
    const bool accepted = tracker.cold_start(frame, &result);
    micros.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
    ASSERT_TRUE(tracker.fit(2).cramer_rao_bound(truth, &bound));
    bool close = result.num_dipoles == 2;
    double worst = 0.0;
    for (int j = 0; j < 2 && close; ++j) {
      const auto ju = static_cast<std::size_t>(j);
      double nearest = 1.0;
      for (int f = 0; f < result.num_dipoles; ++f)
        nearest = std::min(nearest, (result.dipoles[static_cast<std::size_t>(f)].position - truth.dipoles[ju].position).norm());
      const double tol = std::max(1e-3, 5.0 * bound.dipoles[ju].sigma_position.norm());
      worst = std::max(worst, nearest / tol);
      close = close && nearest <= tol;
    }
    if (accepted && close) {
      ++success;
      continue;
    }
    if (!accepted) ++not_accepted; else if (result.num_dipoles != 2) ++wrong_count; else ++too_far;
    std::printf("FAIL pose %d: truth (%.1f, %.1f, %.1f) and (%.1f, %.1f, %.1f) mm; %s, %d magnets, chi2/dof %.2f, "
                "worst error / tolerance %.2f\n",
                i, truth.dipoles[0].position.x() * 1e3, truth.dipoles[0].position.y() * 1e3,
                truth.dipoles[0].position.z() * 1e3, truth.dipoles[1].position.x() * 1e3,
                truth.dipoles[1].position.y() * 1e3, truth.dipoles[1].position.z() * 1e3,
                accepted ? "accepted" : "NOT accepted", result.num_dipoles, result.chi2_per_dof, worst);
  }
  std::sort(micros.begin(), micros.end());
  const double rate = static_cast<double>(success) / kPoses;
  std::printf("two-magnet cold start: %d / %d poses (%.2f %%): %d not accepted, %d with the wrong count, %d too far; "
              "time median %.0f us, p90 %.0f us, max %.0f us\n",
              success, kPoses, 100.0 * rate, not_accepted, wrong_count, too_far, micros[micros.size() / 2],
              micros[micros.size() * 9 / 10], micros.back());
  EXPECT_GE(rate, 0.99);
}

}  // namespace
}  // namespace magtrack
