// Temperature compensation on the simulated array (issue 17): the device's sensors drift with the board
// temperature (0.023 %/C gains, 27 nT/C offsets per axis with a per-sensor spread, docs/simulation.md).
// A calibration from sets at 15 C and 35 C (calibrate_over_temperature) tracks the paper's circle at
// 45 C within 1.2x the Cramer-Rao bound, where a 25 C calibration gives several times it, and at 25 C
// no worse than a 25 C calibration. The frames are the same in every run (same device, same seeds): only
// the calibration differs.
#include "magtrack/calibration.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <optional>

#include "magtrack/calibration_file.hpp"
#include "magtrack/session.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/sim_device.hpp"

namespace magtrack {
namespace {

constexpr std::uint64_t kSeed = 1;  // SimulationOptions' default device
constexpr std::size_t kReadings = 2000;

// RMS position error / mean Cramer-Rao bound of the circle tracked at `temperature_c` with `cal`
// (nullopt: the simulator's exact calibration at the reference temperature, the Session's default).
double ratio_to_bound(double temperature_c, const std::optional<Calibration>& cal, std::uint64_t* converged = nullptr) {
  SessionOptions o;
  o.simulation = SimulationOptions{};
  o.simulation->seed = kSeed;
  o.simulation->frames = 2000;
  o.simulation->temperature_c = temperature_c;
  o.fit_timing = false;
  if (cal) o.calibration = *cal;
  Session s(o);
  s.run([](const SessionFrame&) {});
  const SessionCounters& c = s.counters();
  if (converged != nullptr) *converged = c.error_count;
  const double rms = std::sqrt(c.squared_error_sum_mm2 / static_cast<double>(c.error_count));
  return rms / (c.bound_sum_mm / static_cast<double>(c.bound_count));
}

// The Session's simulated device (same seed, same sensor errors), acquired at temperature_c.
CalibrationSet acquisition(double temperature_c, std::uint64_t rng_seed) {
  sim::SyntheticArray a = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), kSeed);
  a.temperature_c = temperature_c;
  CalibrationSet set = sim::attitude_calibration_set(a, kReadings, rng_seed, temperature_c);
  for (const auto& s : a.geometry.sensors) set.ids.push_back(s.id);
  return set;
}

CalibrationOptions options(const CalibrationSet& set) {
  CalibrationOptions o;
  o.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
  return options_for_array(SensorArray::paper_3_plus_5(), set, o);
}

TEST(TemperatureCompensation, TracksAt45CWithinTheBoundFromSetsAt15And35) {
  const CalibrationSet at15 = acquisition(15.0, 11), at35 = acquisition(35.0, 12), at25 = acquisition(25.0, 13);
  const std::vector<CalibrationSet> sets{at15, at35};
  const Calibration compensated = calibrate_over_temperature(sets, options(at15));
  ASSERT_TRUE(compensated.accepted) << compensated.summary;
  ASSERT_TRUE(compensated.temperature_compensated);
  EXPECT_DOUBLE_EQ(compensated.temperature_c, 25.0);
  const Calibration single = calibrate(at25, options(at25));
  ASSERT_TRUE(single.accepted) << single.summary;
  std::printf("%s", compensated.summary.c_str());

  // The measured drift against the device's own (gain tempco 0.023 %/C on every axis, relative to the
  // gain at 25 C, the reference; offsets per axis): every one of the 48 within 4 sigma (a family-wise
  // bound: 48 x 6e-5 = 0.3 % for right sigmas), and the RMS of error / sigma printed.
  const sim::SyntheticArray truth = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), kSeed);
  double sq_gain = 0.0, sq_offset = 0.0;
  for (std::size_t k = 0; k < truth.size(); ++k) {
    const SensorCalibration& s = compensated.sensors[k];
    for (Eigen::Index i = 0; i < 3; ++i) {
      const double zg = (s.gain_drift_per_c(i) - truth.errors[k].gain_tempco) / s.sigma_gain_drift_per_c(i);
      const double zo = (s.offset_drift_ut_per_c(i) - truth.errors[k].offset_tempco(i) * 1e6) / s.sigma_offset_drift_ut_per_c(i);
      EXPECT_LT(std::abs(zg), 4.0) << "sensor " << k << " axis " << i;
      EXPECT_LT(std::abs(zo), 4.0) << "sensor " << k << " axis " << i;
      sq_gain += zg * zg;
      sq_offset += zo * zo;
    }
  }
  std::printf("drift error / sigma, rms over 24: gain %.2f, offset %.2f\n", std::sqrt(sq_gain / 24), std::sqrt(sq_offset / 24));

  std::uint64_t n_exact45 = 0, n_single45 = 0, n_comp45 = 0, n_single25 = 0, n_comp25 = 0;
  const double exact45 = ratio_to_bound(45.0, std::nullopt, &n_exact45);
  const double single45 = ratio_to_bound(45.0, single, &n_single45);
  const double comp45 = ratio_to_bound(45.0, compensated, &n_comp45);
  const double single25 = ratio_to_bound(25.0, single, &n_single25);
  const double comp25 = ratio_to_bound(25.0, compensated, &n_comp25);
  std::printf("RMS position error / Cramer-Rao bound on the circle (converged poses of 2000):\n"
              "  at 45 C: exact 25 C calibration %.2f (%llu), measured 25 C calibration %.2f (%llu), compensated "
              "(15 + 35 C) %.3f (%llu)\n"
              "  at 25 C: measured 25 C calibration %.3f (%llu), compensated %.3f (%llu)\n",
              exact45, static_cast<unsigned long long>(n_exact45), single45, static_cast<unsigned long long>(n_single45),
              comp45, static_cast<unsigned long long>(n_comp45), single25, static_cast<unsigned long long>(n_single25),
              comp25, static_cast<unsigned long long>(n_comp25));
  EXPECT_EQ(n_comp45, 2000u) << "every pose converges with the compensated calibration";
  EXPECT_EQ(n_comp25, 2000u);
  EXPECT_LT(comp45, 1.2);
  EXPECT_GT(single45, 2.0);  // what compensation is for: the uncompensated one is far off
  // The same frames: only the calibrations differ (statistically each ~ sigma / sqrt 2000 from the truth).
  EXPECT_LT(comp25, single25 * 1.02);

  // The alert: inside the calibrated range plus the margin, none; beyond, recalibrate.
  EXPECT_FALSE(check_temperature(compensated, 39.0).recalibrate());
  EXPECT_FALSE(check_temperature(compensated, 12.0).recalibrate());
  EXPECT_TRUE(check_temperature(compensated, 45.0).recalibrate());
  EXPECT_TRUE(check_temperature(single, 35.0).recalibrate());
}

}  // namespace
}  // namespace magtrack
