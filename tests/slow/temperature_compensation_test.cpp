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

#include "calibration_sets.hpp"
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
double ratio_to_bound(double temperature_c, const std::optional<Calibration>& cal) {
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
  EXPECT_GT(c.error_count, 1900u);
  const double rms = std::sqrt(c.squared_error_sum_mm2 / static_cast<double>(c.error_count));
  return rms / (c.bound_sum_mm / static_cast<double>(c.bound_count));
}

// The Session's simulated device (same seed, same sensor errors), acquired at temperature_c.
CalibrationSet acquisition(double temperature_c, std::uint64_t rng_seed) {
  sim::SyntheticArray a = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), kSeed);
  a.temperature_c = temperature_c;
  CalibrationSet set = testing::random_attitude_set(a, kReadings, rng_seed, temperature_c);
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

  // The measured drift against the device's own (gain tempco 0.023 %/C on every axis; offsets per axis).
  const sim::SyntheticArray truth = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), kSeed);
  int within = 0, total = 0;
  for (std::size_t k = 0; k < truth.size(); ++k) {
    const SensorCalibration& s = compensated.sensors[k];
    for (Eigen::Index i = 0; i < 3; ++i) {
      const double g_true = truth.errors[k].gain_tempco;  // relative to the gain at 25 C, the reference
      within += std::abs(s.gain_drift_per_c(i) - g_true) <= 3 * s.sigma_gain_drift_per_c(i) ? 1 : 0;
      within += std::abs(s.offset_drift_ut_per_c(i) - truth.errors[k].offset_tempco(i) * 1e6) <=
                        3 * s.sigma_offset_drift_ut_per_c(i)
                    ? 1
                    : 0;
      total += 2;
    }
  }
  EXPECT_GE(within, total - 1) << "drift coefficients beyond 3 sigma of the truth";

  const double exact45 = ratio_to_bound(45.0, std::nullopt);
  const double single45 = ratio_to_bound(45.0, single);
  const double comp45 = ratio_to_bound(45.0, compensated);
  const double single25 = ratio_to_bound(25.0, single);
  const double comp25 = ratio_to_bound(25.0, compensated);
  std::printf("RMS position error / Cramer-Rao bound on the circle:\n"
              "  at 45 C: exact 25 C calibration %.2f, measured 25 C calibration %.2f, compensated (15 + 35 C) %.2f\n"
              "  at 25 C: measured 25 C calibration %.3f, compensated %.3f\n",
              exact45, single45, comp45, single25, comp25);
  EXPECT_LT(comp45, 1.2);
  EXPECT_GT(single45, 2.0);  // what compensation is for: the uncompensated one is far off
  EXPECT_LT(comp25, single25 * 1.03 + 0.01);

  // The alert: inside the calibrated range plus the margin, none; beyond, recalibrate.
  EXPECT_FALSE(check_temperature(compensated, 39.0).recalibrate());
  EXPECT_FALSE(check_temperature(compensated, 12.0).recalibrate());
  EXPECT_TRUE(check_temperature(compensated, 45.0).recalibrate());
  EXPECT_TRUE(check_temperature(single, 35.0).recalibrate());
}

}  // namespace
}  // namespace magtrack
