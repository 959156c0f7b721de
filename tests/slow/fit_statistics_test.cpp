// Statistical accuracy of DipoleFit against the Cramer-Rao bound (issue: "Accuracy to reach").
// Fixed seeds; tolerances from sampling statistics: with N = 2000 fits, the relative standard error of a
// sample standard deviation is 1/sqrt(2(N-1)) = 1.6 %, so the 5 % bound is a 3-sigma test.
#include <gtest/gtest.h>
#include <magtrack/dipole_fit.hpp>

#include <Eigen/Geometry>
#include <cmath>
#include <random>
#include <vector>

#include "fit_fixtures.hpp"

namespace magtrack {
namespace {

constexpr int kFits = 2000;
constexpr double kNoise = 0.15e-6;

struct Moments {
  double sum = 0, sum_sq = 0;
  int n = 0;
  void add(double v) {
    sum += v;
    sum_sq += v * v;
    ++n;
  }
  double mean() const { return sum / n; }
  double stddev() const { return std::sqrt((sum_sq - sum * sum / n) / (n - 1)); }
};

TEST(FitStatistics, StaticMagnetAt27mmIsEfficientAndUnbiased) {
  const DipoleState truth = testing::paper_static_truth(27e-3);
  DipoleFit fit(SensorArray::paper_3_plus_5(), DipoleFitOptions{});
  DipoleFitResult bound;
  ASSERT_TRUE(fit.cramer_rao_bound(truth, &bound));

  std::mt19937_64 rng(20210103);
  FieldFrame frame(8);
  DipoleFitResult r;
  std::array<Moments, 3> pos, bg;
  Moments mag;
  for (int i = 0; i < kFits; ++i) {
    testing::noisy_frame(fit, truth, kNoise, rng, &frame);
    ASSERT_TRUE(fit.fit(frame, truth, &r)) << r.summary();
    for (int c = 0; c < 3; ++c) {
      pos[static_cast<std::size_t>(c)].add(r.dipoles[0].position[c]);
      bg[static_cast<std::size_t>(c)].add(r.background[c]);
    }
    mag.add(r.dipoles[0].moment_magnitude);
  }
  const double n = kFits;
  double var_r = 0, bound_r = 0;
  for (int c = 0; c < 3; ++c) {
    const auto& p = pos[static_cast<std::size_t>(c)];
    const double s = bound.dipoles[0].sigma_position[c];
    EXPECT_NEAR(p.mean(), truth.dipoles[0].position[c], 3 * s / std::sqrt(n)) << "position bias, axis " << c;
    var_r += p.stddev() * p.stddev();
    bound_r += s * s;
    const auto& b = bg[static_cast<std::size_t>(c)];
    const double sb = bound.sigma_background[c];
    EXPECT_NEAR(b.stddev() / sb, 1.0, 0.05) << "B0 spread, axis " << c;
    EXPECT_NEAR(b.mean(), truth.background[c], 3 * sb / std::sqrt(n)) << "B0 bias, axis " << c;
  }
  // sigma_r = sqrt(sx^2 + sy^2 + sz^2), the paper's figure (131 um measured on its prototype).
  EXPECT_NEAR(std::sqrt(var_r / bound_r), 1.0, 0.05);
  const double sm = bound.dipoles[0].sigma_moment_magnitude;
  EXPECT_NEAR(mag.stddev() / sm, 1.0, 0.05);
  EXPECT_NEAR(mag.mean(), truth.dipoles[0].moment.norm(), 3 * sm / std::sqrt(n));
  RecordProperty("sigma_r_um", std::to_string(std::sqrt(var_r) * 1e6));
  RecordProperty("bound_sigma_r_um", std::to_string(std::sqrt(bound_r) * 1e6));
}

// The paper's Figure 5 (circle of 10 mm radius at z = 26 mm, radial moment) and Figure 6 (the same with
// the array turned about x in the background field): tracked frame by frame with warm starts, the RMS
// position error must match the bound averaged over the trajectory within 10 %.
void track_circle(bool rotating_background, std::uint64_t seed) {
  DipoleFit fit(SensorArray::paper_3_plus_5(), DipoleFitOptions{});
  const Eigen::Vector3d b_earth(20e-6, -5e-6, -43e-6);
  std::mt19937_64 rng(seed);
  FieldFrame frame(8);
  DipoleFitResult r, bound;
  DipoleState truth = testing::paper_static_truth(26e-3);
  DipoleState guess = truth;
  double err2 = 0, bound2 = 0;
  for (int i = 0; i < kFits; ++i) {
    const double phase = 2 * M_PI * i / 500.0;  // 4 turns
    truth.dipoles[0].position = Eigen::Vector3d(10e-3 * std::cos(phase), 10e-3 * std::sin(phase), 26e-3);
    truth.dipoles[0].moment = 1.6e-3 * Eigen::Vector3d(std::cos(phase), std::sin(phase), 0.0);
    if (rotating_background) {  // one turn about x and back over the run
      const double angle = 2 * M_PI * std::sin(M_PI * i / kFits);
      truth.background = Eigen::AngleAxisd(angle, Eigen::Vector3d::UnitX()).toRotationMatrix().transpose() * b_earth;
    } else {
      truth.background = b_earth;
    }
    testing::noisy_frame(fit, truth, kNoise, rng, &frame);
    ASSERT_TRUE(fit.fit(frame, guess, &r)) << "frame " << i << ": " << r.summary();
    guess = r.state();
    ASSERT_TRUE(fit.cramer_rao_bound(truth, &bound));
    err2 += (r.dipoles[0].position - truth.dipoles[0].position).squaredNorm();
    bound2 += bound.dipoles[0].sigma_position.squaredNorm();
  }
  EXPECT_NEAR(std::sqrt(err2 / bound2), 1.0, 0.10);
}

TEST(FitStatistics, CircleTrajectoryReachesTheBound) { track_circle(false, 5); }
TEST(FitStatistics, RotatingArrayDoesNotDisturbThePosition) { track_circle(true, 6); }

}  // namespace
}  // namespace magtrack
