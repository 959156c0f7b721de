// The calibration's standard errors against the real errors over many synthetic devices (issue 17):
// the reported sigma must predict the error (|error| <= 3 sigma for >= 99 % of the parameters, and the
// RMS of error / sigma near 1, so a sigma too large fails too), for a full-sphere acquisition and for
// the bench mistake of turning the board through the upper hemisphere only; the precision gate rejects
// the latter and passes the former. K = 8 (the paper's array), N = 2000, noise 0.15 uT, non-orthogonality
// and mounting rotations up to 3 deg, B0 given.
#include <magtrack/sim_device.hpp>
#include "magtrack/calibration.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>
#include <vector>

#include "magtrack/sim.hpp"

namespace magtrack {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr int kDevices = 40;

// error / sigma of each kind of parameter, pooled over devices, sensors and axes.
struct Scores {
  std::array<std::vector<double>, 4> z;  // offset, gain, non-orthogonality, rotation
  std::array<std::vector<double>, 4> sigma_at_worst_axis;
};
constexpr std::array<const char*, 4> kKinds{"offset", "gain", "non-orthogonality", "rotation"};

sim::SyntheticArray device(int d) {
  sim::SensorErrorOptions eo;
  eo.non_orthogonality_max = 3.0 * kDeg;
  eo.mounting_max = 3.0 * kDeg;
  return sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), static_cast<std::uint64_t>(3000 + d), eo);
}

CalibrationOptions known_field() {
  CalibrationOptions o;
  o.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
  return o;
}

void score(const sim::SyntheticArray& a, const Calibration& cal, Scores& s) {
  for (std::size_t k = 0; k < a.size(); ++k) {
    const SensorCalibration& c = cal.sensors[k];
    const Eigen::Vector3d off = (c.offset_ut - a.errors[k].offset_at(a.temperature_c) * 1e6).cwiseQuotient(c.sigma_offset_ut);
    const Eigen::Vector3d gain = (c.gain - a.errors[k].gain).cwiseQuotient(c.sigma_gain);
    const Eigen::Vector3d non =
        (c.non_orthogonality_deg - a.errors[k].non_orthogonality / kDeg).cwiseQuotient(c.sigma_non_orthogonality_deg);
    for (Eigen::Index i = 0; i < 3; ++i) {
      s.z[0].push_back(off(i));
      s.z[1].push_back(gain(i));
      s.z[2].push_back(non(i));
    }
    s.sigma_at_worst_axis[0].push_back(c.sigma_offset_ut.maxCoeff() * 1e3);
    s.sigma_at_worst_axis[1].push_back(c.sigma_gain.maxCoeff() * 100);
    s.sigma_at_worst_axis[2].push_back(c.sigma_non_orthogonality_deg.maxCoeff());
    if (k == 0) continue;
    const Eigen::AngleAxisd e(c.R.transpose() * a.R(0).transpose() * a.R(k));
    const Eigen::Vector3d rot = (e.angle() * e.axis() / kDeg).cwiseQuotient(c.sigma_rotation_deg);
    for (Eigen::Index i = 0; i < 3; ++i) s.z[3].push_back(rot(i));
    s.sigma_at_worst_axis[3].push_back(c.sigma_rotation_deg.maxCoeff());
  }
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// Every kind: >= 99 % within 3 sigma, RMS of the scores within [0.8, 1.25] (the spread of an RMS over
// 960 scores is ~3 %; the margin covers the first-order approximation).
void expect_sigmas_predict(const Scores& s, const char* acquisition) {
  std::printf("%s acquisition, %d devices x 8 sensors:\n", acquisition, kDevices);
  for (std::size_t i = 0; i < 4; ++i) {
    const auto& z = s.z[i];
    double sq = 0.0;
    std::size_t within = 0;
    for (double v : z) {
      sq += v * v;
      within += std::abs(v) <= 3.0 ? 1u : 0u;
    }
    const double rms = std::sqrt(sq / static_cast<double>(z.size()));
    const double share = static_cast<double>(within) / static_cast<double>(z.size());
    std::printf("  %-18s %4zu values: %.2f %% within 3 sigma, rms(error / sigma) %.3f, median worst-axis sigma %.4g %s\n",
                kKinds[i], z.size(), 100 * share, rms, median(s.sigma_at_worst_axis[i]),
                i == 0 ? "nT" : (i == 1 ? "%" : "deg"));
    EXPECT_GE(share, 0.99) << acquisition << " " << kKinds[i];
    EXPECT_GT(rms, 0.8) << acquisition << " " << kKinds[i];
    EXPECT_LT(rms, 1.25) << acquisition << " " << kKinds[i];
  }
}

TEST(CalibrationPrecision, FullSphereSigmasPredictTheErrorsAndPassTheGate) {
  Scores s;
  for (int d = 0; d < kDevices; ++d) {
    const sim::SyntheticArray a = device(d);
    const Calibration cal = calibrate(sim::attitude_calibration_set(a, 2000, 7 * static_cast<std::uint64_t>(d) + 1,
                                                                   a.temperature_c),
                                      known_field());
    ASSERT_TRUE(cal.accepted) << "device " << d << "\n" << cal.summary;
    EXPECT_TRUE(cal.guidance.empty()) << "device " << d << "\n" << cal.summary;
    score(a, cal, s);
  }
  expect_sigmas_predict(s, "full-sphere");
}

TEST(CalibrationPrecision, UpperHemisphereSigmasPredictTheErrorsAndTheGateRejects) {
  Scores s;
  int rejected = 0, advised = 0;
  for (int d = 0; d < kDevices; ++d) {
    const sim::SyntheticArray a = device(d);
    const CalibrationSet set = sim::attitude_calibration_set(a, 2000, 7 * static_cast<std::uint64_t>(d) + 2, a.temperature_c, sim::AttitudeCoverage::kUpperHemisphere);
    const Calibration cal = calibrate(set, known_field());
    bool poorly = false;
    for (const auto& r : cal.reasons) poorly = poorly || r.find("poorly determined") != std::string::npos;
    rejected += !cal.accepted && poorly ? 1 : 0;
    bool down = false;
    for (const auto& g : cal.guidance) down = down || g.find("z axis pointing down: turn it upside down") != std::string::npos;
    advised += down ? 1 : 0;
    if (d == 0) std::printf("device 0, upper hemisphere:\n%s", cal.summary.c_str());
    // The sigmas hold whether or not the gate accepts: score the fit itself.
    CalibrationOptions o = known_field();
    o.precision_gate = false;
    score(a, calibrate(set, o), s);
  }
  EXPECT_EQ(rejected, kDevices);
  EXPECT_EQ(advised, kDevices);
  expect_sigmas_predict(s, "upper-hemisphere");
}

}  // namespace
}  // namespace magtrack
