// DipoleFit with 2 to 4 dipoles: the variable-projection solver (dipole_fit_varpro.cpp, the several-magnet
// warm fit) against the full-parameter Levenberg-Marquardt solver, an independent implementation of the
// same least squares, reached through a Huber loss whose corner (1e6 sigma) no residual meets. On noisy
// frames, with a sensor dropped from some, both must find the same minimum, chi-square and covariance;
// and the fit must not allocate; finite magnets among several fall back to the full-parameter solver.
#include <gtest/gtest.h>
#include <magtrack/dipole_fit.hpp>

#include <cmath>
#include <random>

#include "allocation_counter.hpp"
#include "fit_fixtures.hpp"

namespace magtrack {
namespace {

using testing::noisy_frame;
using testing::perturbed;

// n magnets (2..4) over two 4 x 4 boards at 15 mm pitch, 16 mm apart (K = 32), or one board for n = 2.
DipoleState magnets(int n) {
  DipoleState s;
  s.num_dipoles = n;
  for (int j = 0; j < n; ++j) {
    const Eigen::Vector3d u = Eigen::Vector3d(std::cos(j), std::sin(j), 0.5 * j - 0.7).normalized();
    s.dipoles[static_cast<std::size_t>(j)] = {
        Eigen::Vector3d(j % 2 ? 12e-3 : -11e-3, j / 2 ? 10e-3 : -9e-3, 25e-3 + 2e-3 * j), 1.6e-3 * u};
  }
  s.background = Eigen::Vector3d(20e-6, -5e-6, -43e-6);
  return s;
}

SensorArray array_for(int n) {
  return n == 2 ? SensorArray::grid(4, 4, 15e-3) : SensorArray::grid(4, 4, 15e-3, 0.0, 2);
}

// Covariances equal entry by entry, relative to sqrt(C_rr C_cc) of b.
void expect_same_covariance(const DipoleFitResult& a, const DipoleFitResult& b, int rows, double tol) {
  ASSERT_EQ(a.covariance.rows(), b.covariance.rows());
  ASSERT_GE(a.covariance.rows(), rows);
  double worst = 0.0;
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < rows; ++c) {
      const double scale = std::sqrt(b.covariance(r, r) * b.covariance(c, c));
      worst = std::max(worst, std::abs(a.covariance(r, c) - b.covariance(r, c)) / scale);
    }
  EXPECT_LT(worst, tol);
}

void expect_same_minimum(int n, bool fixed_background) {
  SCOPED_TRACE(::testing::Message() << n << " magnets, fixed background " << fixed_background);
  const SensorArray array = array_for(n);
  const DipoleState truth = magnets(n);
  DipoleFitOptions a;
  a.num_dipoles = n;
  a.function_tolerance = 1e-8;  // both to the bottom of the minimum, so only rounding differs
  if (fixed_background) {
    a.background_model = BackgroundModel::kFixed;
    a.background_vector = truth.background;
  }
  DipoleFitOptions b = a;
  b.loss = RobustLoss::kHuber;
  b.loss_scale = 1e6;
  DipoleFit fast(array, a), reference(array, b);
  std::mt19937_64 rng(static_cast<std::uint64_t>(11 + n));
  FieldFrame frame(array.size());
  const int k = static_cast<int>(array.size());
  const int np = 6 * n + 3;
  for (int i = 0; i < 6; ++i) {
    DipoleState t = truth;
    for (int j = 0; j < n; ++j)
      t.dipoles[static_cast<std::size_t>(j)].position += Eigen::Vector3d(0.5e-3 * i, -0.3e-3 * i, 0.1e-3 * i * j);
    noisy_frame(fast, t, 0.15e-6, rng, &frame);
    frame.valid.assign(array.size(), 1);
    if (i % 2 == 1) frame.valid[static_cast<std::size_t>((3 * i) % k)] = 0;
    const DipoleState start = perturbed(t, 0.7e-3, 0.1, 2e-6);
    DipoleFitResult ra, rb;
    ASSERT_TRUE(fast.fit(frame, start, &ra)) << ra.summary();
    ASSERT_TRUE(reference.fit(frame, start, &rb)) << rb.summary();
    ASSERT_EQ(ra.num_residuals, rb.num_residuals);
    for (int j = 0; j < n; ++j) {
      const auto ju = static_cast<std::size_t>(j);
      const double sigma_p = rb.dipoles[ju].sigma_position.norm();
      EXPECT_LT((ra.dipoles[ju].position - rb.dipoles[ju].position).norm(), 1e-4 * sigma_p)
          << "frame " << i << " dipole " << j;
      EXPECT_LT((ra.dipoles[ju].moment - rb.dipoles[ju].moment).norm(), 1e-4 * rb.dipoles[ju].sigma_moment.norm());
    }
    EXPECT_NEAR(ra.chi2, rb.chi2, 1e-6 * rb.chi2 + 1e-9);
    EXPECT_NEAR(ra.residual_rms, rb.residual_rms, 1e-6 * rb.residual_rms);
    // The fit's covariance against the full-parameter solver's information at the fit's minimum: the
    // same up to the last step (the covariance is the information at the last Jacobian evaluation, one
    // step of ~1e-4 sigma before the minimum at this tolerance, moved by the conditioning of up to 27
    // parameters). The bound at the truth (the same point for both) to rounding.
    const int rows = fixed_background ? np - 3 : np;
    DipoleFitResult at_a, bound_a, bound_b;
    ASSERT_TRUE(reference.cramer_rao_bound(ra.state(), &at_a, frame.valid));
    ASSERT_TRUE(fast.cramer_rao_bound(t, &bound_a, frame.valid));
    ASSERT_TRUE(reference.cramer_rao_bound(t, &bound_b, frame.valid));
    expect_same_covariance(ra, at_a, rows, 1e-5);
    expect_same_covariance(bound_a, bound_b, rows, 1e-10);
  }
}

TEST(MultiDipoleFit, VariableProjectionAgreesWithTheFullParameterSolver) {
  for (int n = 2; n <= kMaxDipoles; ++n)
    for (const bool fixed : {false, true}) expect_same_minimum(n, fixed);
}

TEST(MultiDipoleFit, WarmFitDoesNotAllocate) {
  for (int n = 2; n <= kMaxDipoles; ++n) {
    const SensorArray array = array_for(n);
    const DipoleState truth = magnets(n);
    DipoleFitOptions o;
    o.num_dipoles = n;
    DipoleFit fit(array, o);
    std::mt19937_64 rng(5);
    FieldFrame frame(array.size());
    noisy_frame(fit, truth, 0.15e-6, rng, &frame);
    DipoleFitResult r;
    ASSERT_TRUE(fit.fit(frame, perturbed(truth, 0.5e-3, 0.05, 1e-6), &r)) << r.summary();  // warm-up
    frame.valid[3] = 0;
    CountAllocations counter;
    const bool ok = fit.fit(frame, r.state(), &r);
    EXPECT_EQ(counter.count(), 0) << n << " magnets";
    EXPECT_TRUE(ok) << r.summary();
  }
}

// Finite magnets are not linear in the moment's direction: with a cylinder among several magnets the fit
// falls back to the full-parameter LM (closed-form cylinder Jacobian) and still finds the truth of
// noiseless data; spheres are exactly dipoles and take the variable-projection path.
TEST(MultiDipoleFit, FiniteMagnetsAmongSeveral) {
  const SensorArray array = array_for(2);
  DipoleState truth = magnets(2);
  truth.dipoles[0].position.z() = 14e-3;  // near enough that the disc's size shows (~5 % at 14 mm)
  DipoleFitOptions o;
  o.num_dipoles = 2;
  o.function_tolerance = 1e-10;  // to the bottom: noiseless data
  o.magnets = {MagnetModel::cylinder(4e-3, 2e-3), MagnetModel::point_dipole()};
  DipoleFit fit(array, o);
  FieldFrame frame(array.size());
  fit.predict(truth, &frame);
  DipoleFitResult r;
  ASSERT_TRUE(fit.fit(frame, perturbed(truth, 0.5e-3, 0.05, 1e-6), &r)) << r.summary();
  for (int j = 0; j < 2; ++j) {
    const auto ju = static_cast<std::size_t>(j);
    EXPECT_LT((r.dipoles[ju].position - truth.dipoles[ju].position).norm(), 1e-9) << "magnet " << j;
    EXPECT_LT((r.dipoles[ju].moment - truth.dipoles[ju].moment).norm(), 1e-7 * truth.dipoles[ju].moment.norm());
  }
  // The point-dipole fit of the same frame is biased by the disc's size: the model matters here.
  DipoleFitOptions dipoles;
  dipoles.num_dipoles = 2;
  dipoles.function_tolerance = 1e-10;
  DipoleFit point(array, dipoles);
  DipoleFitResult rp;
  point.fit(frame, perturbed(truth, 0.5e-3, 0.05, 1e-6), &rp);
  EXPECT_GT((rp.dipoles[0].position - truth.dipoles[0].position).norm(), 1e-6);

  DipoleFitOptions spheres = dipoles;
  spheres.magnets = {MagnetModel::sphere(4e-3)};
  DipoleFit sphere_fit(array, spheres);
  DipoleFitResult rs;
  ASSERT_TRUE(sphere_fit.fit(frame, perturbed(truth, 0.5e-3, 0.05, 1e-6), &rs)) << rs.summary();
  EXPECT_LT((rs.dipoles[0].position - rp.dipoles[0].position).norm(), 1e-12);
  EXPECT_NEAR(rs.chi2, rp.chi2, 1e-9 * rp.chi2);
}

}  // namespace
}  // namespace magtrack
