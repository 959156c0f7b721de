// DipoleFit: exact recovery without noise, each parameter model, bad input, robust mode, covariance.
#include <gtest/gtest.h>
#include <magtrack/dipole_fit.hpp>
#include <magtrack/error.hpp>

#include <Eigen/LU>
#include <cmath>
#include <random>

#include "fit_fixtures.hpp"

namespace magtrack {
namespace {

using testing::noisy_frame;
using testing::paper_static_truth;
using testing::perturbed;

void expect_state_near(const DipoleFitResult& r, const DipoleState& t, double pos_tol, double mom_rel, double bg_tol) {
  for (int j = 0; j < t.num_dipoles; ++j) {
    const auto ju = static_cast<std::size_t>(j);
    EXPECT_LT((r.dipoles[ju].position - t.dipoles[ju].position).norm(), pos_tol) << "dipole " << j;
    EXPECT_LT((r.dipoles[ju].moment - t.dipoles[ju].moment).norm() / t.dipoles[ju].moment.norm(), mom_rel);
  }
  EXPECT_LT((r.background - t.background).norm(), bg_tol);
}

struct ModelCase {
  MomentModel moment;
  BackgroundModel background;
  int parameters;
};

class FitModels : public ::testing::TestWithParam<ModelCase> {};

TEST_P(FitModels, RecoversTruthWithoutNoiseFromAPerturbedStart) {
  const auto c = GetParam();
  const DipoleState truth = paper_static_truth();
  DipoleFitOptions o;
  o.moment_model = c.moment;
  o.background_model = c.background;
  o.moment_magnitude = truth.dipoles[0].moment.norm();
  o.background_magnitude = truth.background.norm();
  o.background_vector = truth.background;
  ASSERT_EQ(o.num_parameters(), c.parameters);
  DipoleFit fit(SensorArray::paper_3_plus_5(), o);
  FieldFrame frame(8);
  fit.predict(truth, &frame);
  DipoleFitResult r;
  ASSERT_TRUE(fit.fit(frame, perturbed(truth, 3e-3, 0.2, 5e-6), &r)) << r.summary();
  EXPECT_EQ(r.num_parameters, c.parameters);
  EXPECT_EQ(r.dof, 24 - c.parameters);
  expect_state_near(r, truth, 1e-9, 1e-7, 1e-12);
  EXPECT_LT(r.chi2, 1e-8);
  EXPECT_NEAR(r.dipoles[0].moment_magnitude, truth.dipoles[0].moment.norm(), 1e-10);
  EXPECT_NEAR(r.dipoles[0].polar, M_PI / 2, 1e-6);
  EXPECT_NEAR(r.dipoles[0].azimuth, 0.0, 1e-6);
}

INSTANTIATE_TEST_SUITE_P(AllModels, FitModels,
                         ::testing::Values(ModelCase{MomentModel::kFree, BackgroundModel::kFree, 9},
                                           ModelCase{MomentModel::kKnownMagnitude, BackgroundModel::kFree, 8},
                                           ModelCase{MomentModel::kFree, BackgroundModel::kKnownMagnitude, 8},
                                           ModelCase{MomentModel::kKnownMagnitude, BackgroundModel::kKnownMagnitude, 7},
                                           ModelCase{MomentModel::kFree, BackgroundModel::kFixed, 6}));

TEST(DipoleFit, KnownMagnitudeChartHasNoPoleTrouble) {
  // Moment along +z and -z: a polar-angle parameterisation would be singular exactly here.
  for (double sign : {1.0, -1.0}) {
    DipoleState truth = paper_static_truth();
    truth.dipoles[0].moment = Eigen::Vector3d(0, 0, sign * 1.6e-3);
    DipoleFitOptions o;
    o.moment_model = MomentModel::kKnownMagnitude;
    o.moment_magnitude = 1.6e-3;
    DipoleFit fit(SensorArray::paper_3_plus_5(), o);
    FieldFrame frame(8);
    fit.predict(truth, &frame);
    DipoleFitResult r;
    DipoleState start = perturbed(truth, 2e-3, 0.0, 3e-6);
    start.dipoles[0].moment = Eigen::Vector3d(0.1e-3, -0.1e-3, sign * 1.6e-3);
    ASSERT_TRUE(fit.fit(frame, start, &r)) << r.summary();
    expect_state_near(r, truth, 1e-9, 1e-7, 1e-12);
    EXPECT_TRUE(r.dipoles[0].sigma_position.allFinite());
  }
}

TEST(DipoleFit, TwoDipolesSixteenSensors) {
  SensorArray a;
  for (int i = 0; i < 16; ++i)
    a.sensors.push_back({i, Eigen::Vector3d((i % 4 - 1.5) * 15e-3, (i / 4 - 1.5) * 15e-3, 0.0),
                         Eigen::Matrix3d::Identity()});
  DipoleState truth;
  truth.num_dipoles = 2;
  truth.dipoles[0] = {Eigen::Vector3d(-12e-3, 5e-3, 22e-3), Eigen::Vector3d(1.6e-3, 0.3e-3, 0.2e-3)};
  truth.dipoles[1] = {Eigen::Vector3d(14e-3, -6e-3, 26e-3), Eigen::Vector3d(-0.2e-3, 0.5e-3, 1.5e-3)};
  truth.background = Eigen::Vector3d(20e-6, -5e-6, -43e-6);
  DipoleFitOptions o;
  o.num_dipoles = 2;
  DipoleFit fit(a, o);
  FieldFrame frame(16);
  fit.predict(truth, &frame);
  DipoleFitResult r;
  ASSERT_TRUE(fit.fit(frame, perturbed(truth, 2e-3, 0.1, 3e-6), &r)) << r.summary();
  EXPECT_EQ(r.num_parameters, 15);
  expect_state_near(r, truth, 1e-9, 1e-7, 1e-12);
}

TEST(DipoleFit, RejectsBadInputWithAReason) {
  DipoleFit fit(SensorArray::paper_3_plus_5(), DipoleFitOptions{});
  const DipoleState truth = paper_static_truth();
  FieldFrame frame(8);
  fit.predict(truth, &frame);
  DipoleFitResult r;

  FieldFrame nan_frame = frame;
  nan_frame.field(1, 3) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(fit.fit(nan_frame, truth, &r));
  EXPECT_EQ(r.termination, FitTermination::kNonFiniteInput);

  // The same NaN on a sensor flagged invalid is simply not used.
  nan_frame.valid[3] = 0;
  EXPECT_TRUE(fit.fit(nan_frame, perturbed(truth, 1e-3, 0.05, 1e-6), &r)) << r.summary();
  EXPECT_EQ(r.num_residuals, 21);
  expect_state_near(r, truth, 1e-9, 1e-7, 1e-12);

  FieldFrame few = frame;
  for (std::size_t k = 0; k < 6; ++k) few.valid[k] = 0;  // 6 components for 9 parameters
  EXPECT_FALSE(fit.fit(few, truth, &r));
  EXPECT_EQ(r.termination, FitTermination::kInvalidInput);

  FieldFrame wrong(5);
  EXPECT_FALSE(fit.fit(wrong, truth, &r));
  EXPECT_EQ(r.termination, FitTermination::kInvalidInput);

  DipoleState bad_guess = truth;
  bad_guess.background.x() = std::numeric_limits<double>::infinity();
  EXPECT_FALSE(fit.fit(frame, bad_guess, &r));
  EXPECT_EQ(r.termination, FitTermination::kNonFiniteInput);
}

TEST(DipoleFit, OptionsValidationNamesTheProblem) {
  std::string why;
  DipoleFitOptions o;
  o.moment_model = MomentModel::kKnownMagnitude;  // magnitude missing
  EXPECT_FALSE(o.IsValid(8, &why));
  EXPECT_NE(why.find("moment_magnitude"), std::string::npos);
  DipoleFitOptions w;
  w.sensor_weight = {1.0, 2.0};
  EXPECT_FALSE(w.IsValid(8, &why));
  EXPECT_NE(why.find("sensor_weight"), std::string::npos);
  DipoleFitOptions two;
  two.num_dipoles = 2;
  EXPECT_FALSE(two.IsValid(4, &why));  // 12 components < 15 parameters
  EXPECT_THROW(DipoleFit(SensorArray::paper_3_plus_5(), o), Error);
}

TEST(DipoleFit, ExcludedSensorIsIgnored) {
  DipoleFitOptions o;
  o.excluded_sensor_ids = {5};
  DipoleFit fit(SensorArray::paper_3_plus_5(), o);
  const DipoleState truth = paper_static_truth();
  FieldFrame frame(8);
  fit.predict(truth, &frame);
  frame.field.col(5) += Eigen::Vector3d(80e-6, -40e-6, 10e-6);  // garbage on the excluded sensor
  DipoleFitResult r;
  ASSERT_TRUE(fit.fit(frame, perturbed(truth, 1e-3, 0.05, 1e-6), &r));
  EXPECT_EQ(r.num_residuals, 21);
  expect_state_near(r, truth, 1e-9, 1e-7, 1e-12);
}

TEST(DipoleFit, RobustLossKeepsOneBadSensorFromDraggingTheFit) {
  const DipoleState truth = paper_static_truth();
  std::mt19937_64 rng(7);
  FieldFrame frame(8);
  DipoleFit plain(SensorArray::paper_3_plus_5(), DipoleFitOptions{});
  noisy_frame(plain, truth, 0.15e-6, rng, &frame);
  frame.field.col(2) += Eigen::Vector3d(60e-6, -40e-6, 50e-6);  // a sensor gone bad (~600 sigma)
  DipoleFitResult rp, rh, rc;
  ASSERT_TRUE(plain.fit(frame, truth, &rp));
  DipoleFitOptions oh;
  oh.loss = RobustLoss::kHuber;
  DipoleFit huber(SensorArray::paper_3_plus_5(), oh);
  ASSERT_TRUE(huber.fit(frame, truth, &rh)) << rh.summary();
  DipoleFitOptions oc;
  oc.loss = RobustLoss::kCauchy;
  DipoleFit cauchy(SensorArray::paper_3_plus_5(), oc);
  ASSERT_TRUE(cauchy.fit(frame, truth, &rc)) << rc.summary();
  const double ep = (rp.dipoles[0].position - truth.dipoles[0].position).norm();
  const double eh = (rh.dipoles[0].position - truth.dipoles[0].position).norm();
  const double ec = (rc.dipoles[0].position - truth.dipoles[0].position).norm();
  // The plain fit is dragged well beyond its noise bound; the robust ones stay within a few sigma.
  DipoleFitResult bound;
  ASSERT_TRUE(plain.cramer_rao_bound(truth, &bound));
  const double sigma_r = bound.dipoles[0].sigma_position.norm();
  EXPECT_GT(ep, 5 * sigma_r);
  EXPECT_LT(ec, 4 * sigma_r);
  EXPECT_LT(eh, ep / 2);
  EXPECT_GT(rp.chi2_per_dof, 20.0);  // the plain fit's chi-square tells something is wrong
}

TEST(DipoleFit, CovarianceAtTheSolutionIsTheCramerRaoBound) {
  const DipoleState truth = paper_static_truth();
  DipoleFit fit(SensorArray::paper_3_plus_5(), DipoleFitOptions{});
  FieldFrame frame(8);
  fit.predict(truth, &frame);
  DipoleFitResult r, bound;
  ASSERT_TRUE(fit.fit(frame, perturbed(truth, 1e-3, 0.05, 1e-6), &r));
  ASSERT_TRUE(fit.cramer_rao_bound(truth, &bound));
  ASSERT_EQ(bound.covariance.rows(), 9);
  // The fit may take its covariance from the information one final step before its solution. Without
  // noise, LM converges quadratically to the exact solution, and the final step (chi2 change below
  // function_tolerance) is far below 0.01 sigma_r (~0.2 um): H ~ 1/r^8 moves by at most
  // 8 * 0.2 um / 11 mm (nearest sensor) ~ 1.5e-4 relative.
  EXPECT_LT((r.covariance - bound.covariance).norm(), 1.5e-4 * bound.covariance.norm());
  // The bound scales with the noise: half the noise, half the sigma.
  DipoleFitOptions o;
  o.noise_sigma = 0.075e-6;
  DipoleFit quiet(SensorArray::paper_3_plus_5(), o);
  DipoleFitResult qb;
  ASSERT_TRUE(quiet.cramer_rao_bound(truth, &qb));
  EXPECT_NEAR(qb.dipoles[0].sigma_position.norm() * 2, bound.dipoles[0].sigma_position.norm(),
              1e-9 * bound.dipoles[0].sigma_position.norm());
  EXPECT_FALSE(r.summary().empty());
}

// The information matrix from the analytic Jacobian (variable projection's closed forms for one dipole,
// the general blocks for two, a fixed background) against central finite differences of predict():
// cov^-1 = J^T J / sigma^2 over the SI parameters (per dipole position, moment; then B0 when free).
void expect_bound_matches_finite_differences(const SensorArray& array, const DipoleFitOptions& o,
                                             const DipoleState& truth) {
  DipoleFit fit(array, o);
  DipoleFitResult bound;
  ASSERT_TRUE(fit.cramer_rao_bound(truth, &bound));
  const bool free_bg = o.background_model == BackgroundModel::kFree;
  const int np = 6 * truth.num_dipoles + (free_bg ? 3 : 0);
  const auto k = static_cast<Eigen::Index>(array.size());
  Eigen::MatrixXd j(3 * k, np);
  auto param = [&](DipoleState& s, int p) -> double& {
    if (p < 6 * truth.num_dipoles) {
      auto& d = s.dipoles[static_cast<std::size_t>(p / 6)];
      return p % 6 < 3 ? d.position[p % 6] : d.moment[p % 6 - 3];
    }
    return s.background[p - 6 * truth.num_dipoles];
  };
  FieldFrame plus(array.size()), minus(array.size());
  for (int p = 0; p < np; ++p) {
    DipoleState a = truth, b = truth;
    const double h = p % 6 < 3 && p < 6 * truth.num_dipoles ? 1e-7 : (p < 6 * truth.num_dipoles ? 1e-8 : 1e-9);
    param(a, p) += h;
    param(b, p) -= h;
    fit.predict(a, &plus);
    fit.predict(b, &minus);
    for (Eigen::Index s = 0; s < k; ++s) j.block(3 * s, p, 3, 1) = (plus.field.col(s) - minus.field.col(s)) / (2 * h);
  }
  const Eigen::MatrixXd info = j.transpose() * j / (o.noise_sigma * o.noise_sigma);
  const Eigen::MatrixXd expected = info.fullPivLu().inverse();
  const Eigen::MatrixXd cov = bound.covariance.topLeftCorner(np, np);
  // Scale-free comparison: each entry relative to sqrt(C_ii C_jj) (1 on the diagonal).
  for (int a = 0; a < np; ++a)
    for (int b = 0; b < np; ++b)
      EXPECT_NEAR(cov(a, b) / std::sqrt(expected(a, a) * expected(b, b)),
                  expected(a, b) / std::sqrt(expected(a, a) * expected(b, b)), 1e-6)
          << "entry " << a << ", " << b;
}

TEST(DipoleFit, BoundMatchesFiniteDifferenceInformation) {
  DipoleFitOptions o;
  expect_bound_matches_finite_differences(SensorArray::paper_3_plus_5(), o, paper_static_truth());
  DipoleState off = paper_static_truth(21e-3);
  off.dipoles[0].position = Eigen::Vector3d(6e-3, -4e-3, 21e-3);
  off.dipoles[0].moment = Eigen::Vector3d(0.4e-3, -0.9e-3, 1.2e-3);
  expect_bound_matches_finite_differences(SensorArray::paper_3_plus_5(), o, off);
  o.background_model = BackgroundModel::kFixed;
  o.background_vector = off.background;
  expect_bound_matches_finite_differences(SensorArray::paper_3_plus_5(), o, off);
  SensorArray grid;
  for (int i = 0; i < 16; ++i)
    grid.sensors.push_back({i, Eigen::Vector3d((i % 4 - 1.5) * 15e-3, (i / 4 - 1.5) * 15e-3, 0.0),
                            Eigen::Matrix3d::Identity()});
  DipoleState two = off;
  two.num_dipoles = 2;
  two.dipoles[1] = {Eigen::Vector3d(14e-3, -6e-3, 26e-3), Eigen::Vector3d(-0.2e-3, 0.5e-3, 1.5e-3)};
  DipoleFitOptions o2;
  o2.num_dipoles = 2;
  expect_bound_matches_finite_differences(grid, o2, two);
}

// The paper's fit runs on a solver specialised for one dipole (variable projection, background in
// closed form); the full-parameter Levenberg-Marquardt solver is an independent implementation of the
// same least squares, reached here through a Huber loss whose corner (1e6 sigma) no residual meets.
// On noisy frames, with a sensor dropped from some, both must find the same minimum and covariance.
TEST(DipoleFit, SingleDipoleSolverAgreesWithTheFullParameterSolver) {
  const SensorArray array = SensorArray::paper_3_plus_5();
  DipoleFitOptions plain;
  plain.function_tolerance = 1e-8;  // both to the bottom of the minimum, so only rounding differs
  DipoleFitOptions full = plain;
  full.loss = RobustLoss::kHuber;
  full.loss_scale = 1e6;
  for (const bool fixed_background : {false, true}) {
    DipoleFitOptions a = plain, b = full;
    const DipoleState truth = paper_static_truth(24e-3);
    if (fixed_background) {
      a.background_model = b.background_model = BackgroundModel::kFixed;
      a.background_vector = b.background_vector = truth.background;
    }
    DipoleFit fast(array, a), reference(array, b);
    std::mt19937_64 rng(7);
    FieldFrame frame(8);
    for (int i = 0; i < 20; ++i) {
      DipoleState t = truth;
      t.dipoles[0].position += Eigen::Vector3d(0.5e-3 * i, -0.3e-3 * i, 0.1e-3 * i);
      noisy_frame(fast, t, 0.15e-6, rng, &frame);
      frame.valid.assign(8, 1);
      if (i % 3 == 1) frame.valid[static_cast<std::size_t>(i % 8)] = 0;
      DipoleFitResult ra, rb;
      const DipoleState start = perturbed(t, 1e-3, 0.1, 2e-6);
      ASSERT_TRUE(fast.fit(frame, start, &ra)) << ra.summary();
      ASSERT_TRUE(reference.fit(frame, start, &rb)) << rb.summary();
      ASSERT_EQ(ra.num_residuals, rb.num_residuals);
      const double sigma_r = rb.dipoles[0].sigma_position.norm();
      EXPECT_LT((ra.dipoles[0].position - rb.dipoles[0].position).norm(), 1e-4 * sigma_r) << "frame " << i;
      EXPECT_LT((ra.dipoles[0].moment - rb.dipoles[0].moment).norm(), 1e-4 * rb.dipoles[0].sigma_moment.norm());
      EXPECT_NEAR(ra.chi2, rb.chi2, 1e-6 * rb.chi2 + 1e-9);
      EXPECT_NEAR(ra.residual_rms, rb.residual_rms, 1e-6 * rb.residual_rms);
      ASSERT_EQ(ra.covariance.rows(), rb.covariance.rows());
      const int n = fixed_background ? 6 : 9;
      for (int r = 0; r < n; ++r)
        for (int c = 0; c < n; ++c) {
          const double scale = std::sqrt(rb.covariance(r, r) * rb.covariance(c, c));
          EXPECT_NEAR(ra.covariance(r, c) / scale, rb.covariance(r, c) / scale, 1e-6) << r << ", " << c;
        }
      if (!fixed_background) {
        EXPECT_LT((ra.background - rb.background).norm(), 1e-4 * rb.sigma_background.norm());
      }
    }
  }
}

TEST(DipoleFit, DivergesRatherThanReportingAMagnetInsideASensor) {
  DipoleFit fit(SensorArray::paper_3_plus_5(), DipoleFitOptions{});
  FieldFrame frame(8);
  const DipoleState truth = paper_static_truth();
  fit.predict(truth, &frame);
  DipoleState start = truth;
  start.dipoles[0].position = fit.array().sensors[4].position;  // starts exactly on a sensor
  DipoleFitResult r;
  fit.fit(frame, start, &r);
  EXPECT_NE(r.termination, FitTermination::kConverged) << r.summary();
}

}  // namespace
}  // namespace magtrack
