// Calibration accuracy over many synthetic devices (issue 4 numbers): K = 8, N = 2000, noise 0.15 uT,
// offsets ~300 nT, gains a few %, non-orthogonality and mounting rotations up to 3 deg. Bounds: offsets
// within 20 nT, gains within 0.05 %, non-orthogonality and rotation (R0^T Rk) within 0.05 deg.
//
// These bounds sit at about 3 standard deviations of the per-axis estimates at N = 2000 and 0.15 uT
// (e.g. a gain from a sphere fit: sigma ~ noise / (B0 sqrt(N / 5)) = 0.016 %), so over 40 devices x 8
// sensors x 3 axes a few values fall beyond them by chance. The test therefore requires: the 97th
// percentile of each figure (the worst axis of each sensor) within its bound, and every value within
// 1.5 times it.
#include "magtrack/calibration.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <vector>

#include "magtrack/sim.hpp"
#include "magtrack/sim_device.hpp"

namespace magtrack {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

TEST(CalibrationAccuracy, ManyDevicesMeetTheBounds) {
  constexpr int kDevices = 40;
  double worst_offset = 0, worst_gain = 0, worst_nonorth = 0, worst_rot = 0;
  double sum_offset = 0, sum_gain = 0, sum_nonorth = 0, sum_rot = 0;
  std::size_t values = 0;
  std::vector<double> offs, gains, nons, rots;
  for (int d = 0; d < kDevices; ++d) {
    sim::SensorErrorOptions eo;
    eo.non_orthogonality_max = 3.0 * kDeg;
    eo.mounting_max = 3.0 * kDeg;
    const auto seed = static_cast<std::uint64_t>(1000 + d);
    const sim::SyntheticArray a = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), seed, eo);
    const CalibrationSet set = sim::attitude_calibration_set(a, 2000, seed * 7 + 1);
    CalibrationOptions o;
    o.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
    const Calibration cal = calibrate(set, o);
    ASSERT_TRUE(cal.accepted) << "device " << d << "\n" << cal.summary;
    for (std::size_t k = 0; k < a.size(); ++k) {
      const SensorCalibration& c = cal.sensors[k];
      const double off = (a.T(k) * (c.offset - a.O(k))).cwiseAbs().maxCoeff() * 1e9;
      const double gain = (c.gain - a.errors[k].gain).cwiseAbs().maxCoeff();
      const double non = (c.non_orthogonality_deg - a.errors[k].non_orthogonality / kDeg).cwiseAbs().maxCoeff();
      const double rot = Eigen::AngleAxisd(c.R.transpose() * a.R(0).transpose() * a.R(k)).angle() / kDeg;
      worst_offset = std::max(worst_offset, off);
      worst_gain = std::max(worst_gain, gain);
      worst_nonorth = std::max(worst_nonorth, non);
      worst_rot = std::max(worst_rot, rot);
      sum_offset += off;
      sum_gain += gain;
      sum_nonorth += non;
      sum_rot += rot;
      ++values;
      offs.push_back(off);
      gains.push_back(gain);
      nons.push_back(non);
      rots.push_back(rot);
      EXPECT_LT(off, 1.5 * 20.0) << "device " << d << " sensor " << k;
      EXPECT_LT(gain, 1.5 * 0.05e-2) << "device " << d << " sensor " << k;
      EXPECT_LT(non, 1.5 * 0.05) << "device " << d << " sensor " << k;
      EXPECT_LT(rot, 1.5 * 0.05) << "device " << d << " sensor " << k;
    }
  }
  auto p97 = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v[static_cast<std::size_t>(0.97 * static_cast<double>(v.size() - 1))];
  };
  auto beyond = [](const std::vector<double>& v, double bound) {
    return std::count_if(v.begin(), v.end(), [&](double x) { return x >= bound; });
  };
  EXPECT_LT(p97(offs), 20.0);
  EXPECT_LT(p97(gains), 0.05e-2);
  EXPECT_LT(p97(nons), 0.05);
  EXPECT_LT(p97(rots), 0.05);
  const double nv = static_cast<double>(values);
  std::printf("%d devices x 8 sensors, per-sensor worst-axis error: mean / 97th percentile / worst (sensors beyond)\n",
              kDevices);
  std::printf("  offset            %.2f / %.2f / %.2f nT   (bound 20; %td)\n", sum_offset / nv, p97(offs), worst_offset,
              beyond(offs, 20.0));
  std::printf("  gain              %.4f / %.4f / %.4f %%   (bound 0.05; %td)\n", 100 * sum_gain / nv, 100 * p97(gains),
              100 * worst_gain, beyond(gains, 0.05e-2));
  std::printf("  non-orthogonality %.4f / %.4f / %.4f deg (bound 0.05; %td)\n", sum_nonorth / nv, p97(nons),
              worst_nonorth, beyond(nons, 0.05));
  std::printf("  rotation          %.4f / %.4f / %.4f deg (bound 0.05; %td)\n", sum_rot / nv, p97(rots), worst_rot,
              beyond(rots, 0.05));
}

}  // namespace
}  // namespace magtrack
