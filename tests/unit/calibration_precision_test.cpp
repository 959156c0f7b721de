// The calibration's precision and temperature compensation (issue 17): standard errors of every
// parameter, the precision gate and its advice, calibrate_over_temperature and apply() at a temperature.
// The statistical check of the sigmas over many devices is tests/slow/calibration_precision_test.cpp;
// tracking with a compensated calibration, tests/slow/temperature_compensation_test.cpp.
#include <magtrack/sim_device.hpp>
#include "magtrack/calibration.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <string>
#include <vector>

#include "expect_error.hpp"
#include "magtrack/calibration_file.hpp"
#include "magtrack/error.hpp"
#include "magtrack/sim.hpp"

namespace magtrack {
namespace {

sim::SyntheticArray device(double temperature_c = sim::kReferenceTemperatureC) {
  sim::SyntheticArray a = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 21);
  a.temperature_c = temperature_c;
  return a;
}

CalibrationOptions known_field() {
  CalibrationOptions o;
  o.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
  return o;
}

bool any_contains(const std::vector<std::string>& lines, const std::string& needle) {
  for (const auto& l : lines)
    if (l.find(needle) != std::string::npos) return true;
  return false;
}

using testing::expect_error;

TEST(CalibrationPrecision, FullSphereReportsSigmasWithinTheGateAndNoAdvice) {
  const sim::SyntheticArray a = device();
  const Calibration cal = calibrate(sim::attitude_calibration_set(a, 1000, 3, 25.0), known_field());
  ASSERT_TRUE(cal.accepted) << cal.summary;
  EXPECT_TRUE(cal.guidance.empty()) << cal.summary;
  const CalibrationOptions gate;
  const double to_2000 = std::sqrt(1000.0 / 2000.0);
  for (std::size_t k = 0; k < cal.size(); ++k) {
    const SensorCalibration& s = cal.sensors[k];
    ASSERT_TRUE(s.sigma_offset_ut.allFinite() && s.sigma_gain.allFinite() && s.sigma_non_orthogonality_deg.allFinite() &&
                s.sigma_rotation_deg.allFinite())
        << k;
    EXPECT_GT(s.sigma_offset_ut.minCoeff(), 0.0) << k;
    EXPECT_LT(s.sigma_offset_ut.maxCoeff() * to_2000, gate.max_sigma_offset_ut) << k;
    EXPECT_LT(s.sigma_gain.maxCoeff() * to_2000, gate.max_sigma_gain) << k;
    EXPECT_LT(s.sigma_non_orthogonality_deg.maxCoeff() * to_2000, gate.max_sigma_angle_deg) << k;
    if (k == 0)
      EXPECT_EQ(s.sigma_rotation_deg, Eigen::Vector3d::Zero()) << "the reference defines the frame";
    else
      EXPECT_GT(s.sigma_rotation_deg.minCoeff(), 0.0) << k;
  }
  EXPECT_NE(cal.summary.find("precision (1 sigma):"), std::string::npos) << cal.summary;
}

TEST(CalibrationPrecision, UpperHemisphereIsRejectedWithActionableAdvice) {
  const sim::SyntheticArray a = device();
  const CalibrationSet set = sim::attitude_calibration_set(a, 2000, 4, a.temperature_c, sim::AttitudeCoverage::kUpperHemisphere);
  const Calibration cal = calibrate(set, known_field());
  EXPECT_FALSE(cal.accepted) << cal.summary;
  EXPECT_TRUE(any_contains(cal.reasons, "offset poorly determined: sigma")) << cal.summary;
  EXPECT_TRUE(any_contains(cal.reasons, "at 2000 readings, at most 20 nT)")) << cal.summary;
  EXPECT_TRUE(any_contains(cal.guidance, "with sensor 0's z axis pointing down: turn it upside down and rotate it"))
      << cal.summary;
  EXPECT_NE(cal.summary.find("what to do:"), std::string::npos);

  // --accept-imprecise: the same figures, as warnings; the other gates still decide.
  CalibrationOptions lax = known_field();
  lax.precision_gate = false;
  const Calibration accepted = calibrate(set, lax);
  EXPECT_FALSE(any_contains(accepted.reasons, "poorly determined")) << accepted.summary;
  EXPECT_TRUE(any_contains(accepted.guidance, "poorly determined")) << accepted.summary;
  EXPECT_TRUE(any_contains(accepted.guidance, "(accepted: the precision gate is off)")) << accepted.summary;
  EXPECT_EQ(accepted.sensors[3].sigma_gain, cal.sensors[3].sigma_gain);
}

TEST(CalibrationPrecision, CoverageMapCountsEveryUnsaturatedReading) {
  const sim::SyntheticArray a = device();
  const CalibrationSet full = sim::attitude_calibration_set(a, 800, 5, 25.0);
  const Calibration cal = calibrate(full, known_field());
  const CoverageMap map = coverage_map(cal, full, 2, 10);
  ASSERT_EQ(map.counts.size(), 200u);
  std::size_t total = 0, empty_upper = 0;
  for (auto c : map.counts) total += c;
  EXPECT_EQ(total, cal.sensors[2].samples);
  // The upper hemisphere leaves the cells of a field along +z (board z down) empty.
  const CalibrationSet half = sim::attitude_calibration_set(a, 800, 6, a.temperature_c, sim::AttitudeCoverage::kUpperHemisphere);
  const CoverageMap hmap = coverage_map(cal, half, 2, 10);
  for (int j = 0; j < 20; ++j) empty_upper += hmap.at(9, j) == 0 ? 1u : 0u;
  EXPECT_EQ(empty_upper, 20u);
  expect_error([&] { (void)coverage_map(cal, full, 8, 10); }, "coverage_map: sensor 8");
}

TEST(CalibrationPrecision, OptionsRefuseBadPrecisionBounds) {
  CalibrationOptions o;
  o.max_sigma_gain = 0.0;
  std::string why;
  EXPECT_FALSE(o.IsValid(&why));
  EXPECT_NE(why.find("max_sigma_"), std::string::npos) << why;
  o = CalibrationOptions{};
  o.precision_readings = 5;
  EXPECT_FALSE(o.IsValid(&why));
  EXPECT_NE(why.find("precision_readings"), std::string::npos) << why;
}

// ---- Temperature compensation --------------------------------------------------------------------------
class Compensation : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    std::vector<CalibrationSet> sets{sim::attitude_calibration_set(device(15.0), 1500, 7, 15.0),
                                     sim::attitude_calibration_set(device(35.0), 1500, 8, 35.0)};
    cal_ = new Calibration(calibrate_over_temperature(sets, known_field()));
  }
  static void TearDownTestSuite() { delete cal_; }
  static Calibration* cal_;
};
Calibration* Compensation::cal_ = nullptr;

TEST_F(Compensation, DriftCoefficientsMatchTheDevice) {
  const Calibration& cal = *cal_;
  ASSERT_TRUE(cal.accepted) << cal.summary;
  EXPECT_TRUE(cal.temperature_compensated);
  EXPECT_DOUBLE_EQ(cal.temperature_c, 25.0);
  EXPECT_DOUBLE_EQ(cal.temperature_min_c, 15.0);
  EXPECT_DOUBLE_EQ(cal.temperature_max_c, 35.0);
  EXPECT_EQ(cal.readings, 3000u);
  const sim::SyntheticArray a = device();
  for (std::size_t k = 0; k < cal.size(); ++k) {
    const SensorCalibration& s = cal.sensors[k];
    for (Eigen::Index i = 0; i < 3; ++i) {
      // 5 sigma: 48 values, a test that fails on a real mistake, not on chance.
      EXPECT_NEAR(s.gain_drift_per_c(i), a.errors[k].gain_tempco, 5 * s.sigma_gain_drift_per_c(i)) << k << " " << i;
      EXPECT_NEAR(s.offset_drift_ut_per_c(i), a.errors[k].offset_tempco(i) * 1e6, 5 * s.sigma_offset_drift_ut_per_c(i))
          << k << " " << i;
      EXPECT_LT(s.sigma_offset_drift_ut_per_c(i), 2e-3) << "nT/C precision from 2 x 1500 readings 20 C apart";
    }
  }
  EXPECT_NE(cal.summary.find("temperature drift (+- 1 sigma):"), std::string::npos) << cal.summary;
  EXPECT_NE(cal.summary.find("temperature-compensated over 15.0 to 35.0 C"), std::string::npos) << cal.summary;
}

// At 45 C, 10 C beyond the range: the compensated fields match the ideal ones to well under the noise,
// the uncompensated ones are off by the drift (27 nT/C offsets, 0.023 %/C gains over 20 C).
TEST_F(Compensation, ApplyAtATemperatureFollowsTheDrift) {
  const sim::SyntheticArray hot = device(45.0);
  sim::Rng rng(9);
  FieldFrame comp, plain;
  double sq_comp = 0.0, sq_plain = 0.0;
  std::size_t n = 0;
  for (int i = 0; i < 200; ++i) {
    sim::SceneState state;
    state.background = sim::tumbling_attitude(i * 0.7, 3).transpose() * sim::kDefaultEarthField;
    const sim::SyntheticFrame f = hot.sample(state, rng, static_cast<std::uint64_t>(i));
    cal_->apply(f.counts, comp, f.saturated, 45.0);
    cal_->apply(f.counts, plain, f.saturated);
    for (std::size_t k = 0; k < hot.size(); ++k) {
      // Sensor 0's frame (no nominal orientations given), the simulator's array frame up to R(0).
      const Eigen::Vector3d ideal = hot.R(0).transpose() * f.ideal.field.col(static_cast<Eigen::Index>(k));
      sq_comp += (comp.field.col(static_cast<Eigen::Index>(k)) - ideal).squaredNorm();
      sq_plain += (plain.field.col(static_cast<Eigen::Index>(k)) - ideal).squaredNorm();
      ++n;
    }
  }
  const double rms_comp_ut = std::sqrt(sq_comp / static_cast<double>(n)) * 1e6;
  const double rms_plain_ut = std::sqrt(sq_plain / static_cast<double>(n)) * 1e6;
  // Quantisation alone: 1 LSB = 0.15 uT, / sqrt 12 per axis, 0.076 uT over 3 axes.
  EXPECT_LT(rms_comp_ut, 0.09) << "quantisation and calibration error only";
  EXPECT_GT(rms_plain_ut, 0.5);
  // NaN: the reference temperature (no correction), as an uncompensated calibration always is.
  FieldFrame at_nan;
  const sim::SyntheticFrame f = hot.sample(sim::SceneState{}, rng, 0);
  cal_->apply(f.counts, at_nan, f.saturated, std::numeric_limits<double>::quiet_NaN());
  cal_->apply(f.counts, plain, f.saturated);
  EXPECT_EQ(at_nan.field, plain.field);
}

TEST_F(Compensation, FileRoundTripKeepsTheDrift) {
  const Calibration b = calibration_from_json(calibration_to_json(*cal_));
  EXPECT_TRUE(b.temperature_compensated);
  EXPECT_EQ(b.temperature_min_c, 15.0);
  EXPECT_EQ(b.temperature_max_c, 35.0);
  for (std::size_t k = 0; k < b.size(); ++k) {
    EXPECT_EQ(b.sensors[k].gain_drift_per_c, cal_->sensors[k].gain_drift_per_c);
    EXPECT_EQ(b.sensors[k].offset_drift_ut_per_c, cal_->sensors[k].offset_drift_ut_per_c);
    EXPECT_EQ(b.sensors[k].sigma_gain_drift_per_c, cal_->sensors[k].sigma_gain_drift_per_c);
  }
  EXPECT_EQ(b.summary, cal_->summary);
}

TEST(CompensationInput, BadSetsAreRefusedWithTheReason) {
  const sim::SyntheticArray a = device();
  const CalibrationSet warm = sim::attitude_calibration_set(a, 300, 1, 30.0);
  CalibrationSet unknown = sim::attitude_calibration_set(a, 300, 2, 20.0);
  unknown.temperature_c = std::numeric_limits<double>::quiet_NaN();
  expect_error([] { (void)calibrate_over_temperature({}); }, "no calibration sets");
  expect_error([&] { (void)calibrate_over_temperature(std::vector<CalibrationSet>{warm, unknown}); },
               "calibration set 1: its temperature is unknown");
  expect_error([&] { (void)calibrate_over_temperature(std::vector<CalibrationSet>{warm, warm}); },
               "span less than 2 C");
  CalibrationSet other = sim::attitude_calibration_set(a, 300, 3, 10.0);
  other.lsb_per_ut = 13.2;
  expect_error([&] { (void)calibrate_over_temperature(std::vector<CalibrationSet>{warm, other}); },
               "calibration set 1: another range than set 0");
}

}  // namespace
}  // namespace magtrack
