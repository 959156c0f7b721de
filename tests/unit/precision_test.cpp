// precision_map: the Cramer-Rao map over a grid and the paper's Section 4 rule of thumb.
#include <gtest/gtest.h>
#include <magtrack/dipole_fit.hpp>
#include <magtrack/error.hpp>
#include <magtrack/precision.hpp>
#include <magtrack/sim.hpp>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

namespace {

using magtrack::PrecisionMapOptions;

PrecisionMapOptions single_point(double x, double y, double z) {
  PrecisionMapOptions o;
  o.x = {x, x, 1e-3};
  o.y = {y, y, 1e-3};
  o.z = {z, z, 1e-3};
  return o;
}

// The bound straight from DipoleFit, for the comparison.
magtrack::DipoleFitResult direct_bound(const magtrack::SensorArray& array, const PrecisionMapOptions& o,
                                       const Eigen::Vector3d& position, const Eigen::Vector3d& direction) {
  magtrack::DipoleFit fit(array, o.fit_options());
  magtrack::DipoleState truth;
  truth.dipoles[0] = {position, direction.normalized() * o.moment_magnitude};
  truth.background = o.background;
  magtrack::DipoleFitResult r;
  EXPECT_TRUE(fit.cramer_rao_bound(truth, &r));
  return r;
}

TEST(PrecisionMap, GridAxisLevelsIncludeBothEnds) {
  const magtrack::GridAxis a{-25e-3, 25e-3, 5e-3};
  ASSERT_EQ(a.count(), 11u);
  const std::vector<double> v = a.values();
  EXPECT_DOUBLE_EQ(v.front(), -25e-3);
  EXPECT_NEAR(v.back(), 25e-3, 1e-15);
  EXPECT_EQ((magtrack::GridAxis{0.0, 0.0, 1e-3}.count()), 1u);
  EXPECT_EQ((magtrack::GridAxis{0.0, 10e-3, 3e-3}.count()), 4u);  // 0 3 6 9
}

TEST(PrecisionMap, EqualsTheDipoleFitBoundAtThePaperStaticPoint) {
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  const Eigen::Vector3d p(0.0, 0.0, 27e-3);
  for (const int params : {9, 8, 7}) {
    PrecisionMapOptions o = single_point(p.x(), p.y(), p.z());
    ASSERT_TRUE(o.set_parameters(params));
    ASSERT_EQ(o.num_parameters(), params);
    const magtrack::PrecisionMap map = magtrack::precision_map(array, o);
    ASSERT_EQ(map.points.size(), 1u);
    const magtrack::PrecisionPoint& pt = map.at(0, 0, 0);
    ASSERT_EQ(pt.status, magtrack::PointStatus::kOk);
    ASSERT_EQ(pt.per_direction.size(), o.moment_directions.size());
    double worst = 0.0;
    for (std::size_t i = 0; i < o.moment_directions.size(); ++i) {
      const magtrack::DipoleFitResult r = direct_bound(array, o, p, o.moment_directions[i]);
      const Eigen::Vector3d s = r.dipoles[0].sigma_position;
      EXPECT_NEAR(pt.per_direction[i].position, s.norm(), 1e-12 * s.norm()) << params << " dir " << i;
      for (int a = 0; a < 3; ++a) EXPECT_NEAR(pt.per_direction[i].position_axis[a], s[a], 1e-12 * s.norm());
      EXPECT_NEAR(pt.per_direction[i].background, r.sigma_background.norm(), 1e-12 * r.sigma_background.norm() + 1e-20);
      if (params == 9)
        EXPECT_NEAR(pt.per_direction[i].moment_relative, r.dipoles[0].sigma_moment_magnitude / o.moment_magnitude, 1e-12);
      else
        EXPECT_EQ(pt.per_direction[i].moment_relative, 0.0);
      worst = std::max(worst, s.norm());
    }
    EXPECT_DOUBLE_EQ(pt.worst.position, worst);
    EXPECT_LE(pt.median.position, pt.worst.position);
    EXPECT_DOUBLE_EQ(pt.per_direction[static_cast<std::size_t>(pt.worst_direction)].position, worst);
    // Sub-millimetre at the paper's static point (the paper measures 131 um RMS there).
    EXPECT_LT(pt.worst.position, 1e-3) << params;
    EXPECT_GT(pt.worst.position, 1e-6) << params;
  }
}

TEST(PrecisionMap, BoundGrowsWithDistance) {
  PrecisionMapOptions o = single_point(0.0, 0.0, 20e-3);
  o.z = {20e-3, 80e-3, 10e-3};
  const magtrack::PrecisionMap map = magtrack::precision_map(magtrack::SensorArray::paper_3_plus_5(), o);
  ASSERT_EQ(map.zs.size(), 7u);
  for (std::size_t iz = 1; iz < map.zs.size(); ++iz) {
    EXPECT_GT(map.at(0, 0, iz).worst.position, map.at(0, 0, iz - 1).worst.position) << "z " << map.zs[iz];
    EXPECT_GT(map.at(0, 0, iz).median.position, map.at(0, 0, iz - 1).median.position) << "z " << map.zs[iz];
    EXPECT_LE(map.at(0, 0, iz).rule_worst.ratio_max, map.at(0, 0, iz - 1).rule_worst.ratio_max);
  }
  // Far away (80 mm) every sensor sees less than 1/10 of the ambient: the rule says too far.
  EXPECT_EQ(map.at(0, 0, 6).rule_worst.verdict, magtrack::RuleVerdict::kTooFar);
  EXPECT_EQ(map.at(0, 0, 6).rule_worst.sensors_in_range, 0);
  // At 27 mm the paper's rule holds.
  const magtrack::PrecisionMap near = magtrack::precision_map(magtrack::SensorArray::paper_3_plus_5(),
                                                              single_point(0.0, 0.0, 27e-3));
  EXPECT_EQ(near.at(0, 0, 0).rule_worst.verdict, magtrack::RuleVerdict::kOk);
  EXPECT_GE(3 * near.at(0, 0, 0).rule_worst.sensors_in_range, 9);
}

TEST(PrecisionMap, ScalesLinearlyWithTheNoise) {
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  PrecisionMapOptions a = single_point(5e-3, -4e-3, 30e-3);
  PrecisionMapOptions b = a;
  b.noise_sigma = 3.0 * a.noise_sigma;
  const magtrack::PrecisionPoint pa = magtrack::precision_map(array, a).points.at(0);
  const magtrack::PrecisionPoint pb = magtrack::precision_map(array, b).points.at(0);
  EXPECT_NEAR(pb.worst.position, 3.0 * pa.worst.position, 1e-9 * pa.worst.position);
  EXPECT_NEAR(pb.median.position, 3.0 * pa.median.position, 1e-9 * pa.median.position);
  EXPECT_NEAR(pb.worst.moment_relative, 3.0 * pa.worst.moment_relative, 1e-9 * pa.worst.moment_relative);
  EXPECT_NEAR(pb.worst.background, 3.0 * pa.worst.background, 1e-9 * pa.worst.background);
  // The rule does not depend on the noise.
  EXPECT_EQ(pb.rule_worst.sensors_in_range, pa.rule_worst.sensors_in_range);
}

TEST(PrecisionMap, PointsOnASensorAreNotEvaluated) {
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  const Eigen::Vector3d s = array.sensors[3].position;
  const magtrack::PrecisionMap map = magtrack::precision_map(array, single_point(s.x(), s.y(), s.z()));
  EXPECT_EQ(map.points.at(0).status, magtrack::PointStatus::kTooClose);
  EXPECT_TRUE(std::isinf(map.points.at(0).worst.position));
  EXPECT_STREQ(magtrack::to_string(magtrack::PointStatus::kTooClose), "too_close");
}

TEST(PrecisionMap, BadOptionsAreRejectedWithAReason) {
  struct Case {
    const char* mention;
    void (*edit)(PrecisionMapOptions&);
  };
  const std::vector<Case> cases{
      {"step", [](PrecisionMapOptions& o) { o.x.step = 0.0; }},
      {"below min", [](PrecisionMapOptions& o) { o.z = {40e-3, 20e-3, 1e-3}; }},
      {"finite", [](PrecisionMapOptions& o) { o.y.min = std::nan(""); }},
      {"max_points", [](PrecisionMapOptions& o) { o.x.step = 1e-6; }},
      {"moment_magnitude", [](PrecisionMapOptions& o) { o.moment_magnitude = -1.0; }},
      {"moment_directions is empty", [](PrecisionMapOptions& o) { o.moment_directions.clear(); }},
      {"moment_directions[1]", [](PrecisionMapOptions& o) { o.moment_directions[1].setZero(); }},
      {"noise_sigma", [](PrecisionMapOptions& o) { o.noise_sigma = 0.0; }},
      {"background", [](PrecisionMapOptions& o) { o.background.x() = std::numeric_limits<double>::infinity(); }},
      {"non-zero background", [](PrecisionMapOptions& o) {
         o.set_parameters(7);
         o.background.setZero();
       }},
      {"min_sensor_distance", [](PrecisionMapOptions& o) { o.min_sensor_distance = -1.0; }},
  };
  for (const Case& c : cases) {
    PrecisionMapOptions o;
    ASSERT_TRUE(o.IsValid(nullptr));
    c.edit(o);
    std::string why;
    EXPECT_FALSE(o.IsValid(&why)) << c.mention;
    EXPECT_NE(why.find(c.mention), std::string::npos) << "'" << why << "' should mention " << c.mention;
    EXPECT_THROW(magtrack::precision_map(magtrack::SensorArray::paper_3_plus_5(), o), magtrack::Error) << c.mention;
  }
  PrecisionMapOptions o;
  EXPECT_FALSE(o.set_parameters(6));
  EXPECT_EQ(o.num_parameters(), 9);
}

TEST(PrecisionMap, DefaultGridCoversTheTrackerVolume) {
  const PrecisionMapOptions o;
  EXPECT_EQ(o.moment_directions.size(), 7u);
  EXPECT_DOUBLE_EQ(o.moment_magnitude, magtrack::sim::default_magnet_moment());
  const magtrack::PrecisionMap map = magtrack::precision_map(magtrack::SensorArray::paper_3_plus_5(), o);
  EXPECT_EQ(map.points.size(), 11u * 11u * 10u);
  int ok = 0;
  for (const auto& p : map.points) ok += p.status == magtrack::PointStatus::kOk ? 1 : 0;
  EXPECT_EQ(ok, static_cast<int>(map.points.size()));
}

}  // namespace
