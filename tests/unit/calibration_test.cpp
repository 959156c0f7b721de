// Calibration (paper Section 5): recovery of the synthetic sensor model's exact T, O, R; quality gates;
// consistency (Eq. 4); apply(); bad input.
#include "magtrack/calibration.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/sim.hpp"

namespace magtrack {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

Eigen::Matrix3d random_rotation(sim::Rng& rng) {
  Eigen::Quaterniond q(rng.normal(), rng.normal(), rng.normal(), rng.normal());
  return q.normalized().toRotationMatrix();
}

// The array turned to N random attitudes in a homogeneous world field (plus, optionally, a magnet fixed
// in the world at `magnet_position`, m, relative to the array centre). `rotation_axis` non-zero: turns
// about that one axis only.
CalibrationSet record(const sim::SyntheticArray& array, std::size_t n, std::uint64_t seed,
                      const Dipole* world_magnet = nullptr, const Eigen::Vector3d& rotation_axis = Eigen::Vector3d::Zero()) {
  sim::Rng rng(seed);
  CalibrationSet set(array.size());
  set.lsb_per_ut = array.lsb_per_tesla() * 1e-6;
  set.full_scale_ut = sim::full_scale(array.range) * 1e6;
  set.temperature_c = array.temperature_c;
  for (std::size_t i = 0; i < n; ++i) {
    Eigen::Matrix3d q = random_rotation(rng);  // array -> world
    if (rotation_axis.squaredNorm() > 0)
      q = Eigen::AngleAxisd(rng.uniform(0, 2 * std::numbers::pi), rotation_axis.normalized()).toRotationMatrix();
    sim::SceneState state;
    state.background = q.transpose() * sim::kDefaultEarthField;
    if (world_magnet) {
      state.dipoles.push_back({q.transpose() * world_magnet->position, q.transpose() * world_magnet->moment});
      state.shapes.push_back(sim::MagnetShape::point_dipole());
    }
    const sim::SyntheticFrame f = array.sample(state, rng, i);
    set.add(f.counts, f.saturated);
  }
  return set;
}

sim::SyntheticArray device(std::uint64_t seed = 11) {
  sim::SensorErrorOptions eo;
  eo.non_orthogonality_max = 3.0 * kDeg;
  eo.mounting_max = 3.0 * kDeg;
  return sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), seed, eo);
}

CalibrationOptions known_b0() {
  CalibrationOptions o;
  o.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
  return o;
}

struct Errors {
  double offset_nt = 0, gain = 0, non_orthogonality_deg = 0, rotation_deg = 0;
};

Errors recovery_errors(const sim::SyntheticArray& a, const Calibration& cal, double t_tolerance = 1e-3) {
  Errors e;
  const double s = a.lsb_per_tesla();
  for (std::size_t k = 0; k < a.size(); ++k) {
    const SensorCalibration& c = cal.sensors[k];
    const sim::SensorErrorModel& m = a.errors[k];
    e.offset_nt = std::max(e.offset_nt, (a.T(k) * (c.offset - a.O(k))).cwiseAbs().maxCoeff() * 1e9);
    e.gain = std::max(e.gain, (c.gain - m.gain).cwiseAbs().maxCoeff());
    e.non_orthogonality_deg =
        std::max(e.non_orthogonality_deg, (c.non_orthogonality_deg - m.non_orthogonality / kDeg).cwiseAbs().maxCoeff());
    // T against the exact one, as a check of the whole matrix: relative Frobenius error.
    EXPECT_LT((c.T - a.T(k)).norm() / a.T(k).norm(), t_tolerance) << "sensor " << k;
    (void)s;
    const Eigen::Matrix3d truth = a.R(0).transpose() * a.R(k);
    const Eigen::AngleAxisd d(c.R.transpose() * truth);
    e.rotation_deg = std::max(e.rotation_deg, std::abs(d.angle()) / kDeg);
  }
  return e;
}

TEST(Calibration, RecoversTheSyntheticModel) {
  const sim::SyntheticArray a = device();
  const CalibrationSet set = record(a, 2000, 5);
  const Calibration cal = calibrate(set, known_b0());
  ASSERT_TRUE(cal.accepted) << cal.summary;
  EXPECT_EQ(cal.num_parameters(), 93);
  EXPECT_TRUE(cal.field_magnitude_given);
  const Errors e = recovery_errors(a, cal);
  std::printf("max errors: offset %.2f nT, gain %.4f %%, non-orthogonality %.4f deg, rotation %.4f deg\n",
              e.offset_nt, 100 * e.gain, e.non_orthogonality_deg, e.rotation_deg);
  EXPECT_LT(e.offset_nt, 20.0);
  EXPECT_LT(e.gain, 0.05e-2);
  EXPECT_LT(e.non_orthogonality_deg, 0.05);
  EXPECT_LT(e.rotation_deg, 0.05);
  EXPECT_EQ(cal.sensors[0].R, Eigen::Matrix3d::Identity());
  for (const auto& s : cal.sensors) {
    EXPECT_LT(s.residual_rms_ut, 0.3);
    EXPECT_GT(s.coverage, 0.95);
    EXPECT_LT(s.condition, 100.0);
    EXPECT_EQ(s.saturated, 0u);
    EXPECT_FALSE(s.consistency_alert);
  }
}

TEST(Calibration, GeometricResidualAndRobustLossAlsoRecover) {
  const sim::SyntheticArray a = device(12);
  CalibrationSet set = record(a, 300, 6);
  // 2 % of the readings of every sensor corrupted by a 20 uT glitch on every axis.
  for (std::size_t n = 0; n < set.readings(); n += 50)
    for (std::size_t i = 0; i < 3 * set.num_sensors; ++i) set.counts[3 * set.num_sensors * n + i] += 130;
  CalibrationOptions o = known_b0();
  o.residual = CalibrationResidual::kGeometric;
  o.consistency_alert_ut = 3.0;
  o.max_residual_ut = 5.0;  // the RMS includes the glitches
  const Errors plain = recovery_errors(a, calibrate(set, o), 1.0);
  o.loss = RobustLoss::kCauchy;
  o.loss_scale_ut = 0.5;
  const Calibration cal = calibrate(set, o);
  ASSERT_TRUE(cal.accepted) << cal.summary;
  const Errors e = recovery_errors(a, cal, 3e-3);
  std::printf("glitches, geometric residual: offset %.1f nT, gain %.3f %%, rotation %.3f deg; with the Cauchy loss: "
              "%.1f nT, %.3f %%, %.3f deg\n",
              plain.offset_nt, 100 * plain.gain, plain.rotation_deg, e.offset_nt, 100 * e.gain, e.rotation_deg);
  EXPECT_LT(e.offset_nt, 60.0);
  EXPECT_LT(e.gain, 0.2e-2);  // N = 300: about 2.6 times the N = 2000 errors
  EXPECT_LT(e.rotation_deg, 0.2);
  EXPECT_LT(e.offset_nt, plain.offset_nt);
}

TEST(Calibration, ArbitraryScaleIsStatedAndKeepsGainRatios) {
  const sim::SyntheticArray a = device(13);
  const Calibration cal = calibrate(record(a, 800, 7));
  ASSERT_TRUE(cal.accepted) << cal.summary;
  EXPECT_FALSE(cal.field_magnitude_given);
  EXPECT_NE(cal.summary.find("arbitrary"), std::string::npos);
  const double ratio = cal.field_magnitude_ut / (sim::kDefaultEarthField.norm() * 1e6);
  EXPECT_NEAR(ratio, 1.0, 0.05);  // the mean gain is close to 1
  for (std::size_t k = 0; k < a.size(); ++k)
    for (Eigen::Index i = 0; i < 3; ++i) EXPECT_NEAR(cal.sensors[k].gain(i) * ratio, a.errors[k].gain(i), 2e-3);
}

TEST(Calibration, ApplyGivesTheFieldInTheCommonFrameWithoutReallocating) {
  const sim::SyntheticArray a = device(14);
  Calibration cal = calibrate(record(a, 1000, 8), known_b0());
  ASSERT_TRUE(cal.accepted) << cal.summary;
  cal.reference_orientation = a.R(0);  // output in the array frame
  sim::Rng rng(99);
  sim::SceneState state;
  state.background = random_rotation(rng).transpose() * sim::kDefaultEarthField;
  FieldFrame out(a.size());
  const double* data = out.field.data();
  double worst = 0;
  for (int i = 0; i < 20; ++i) {
    const sim::SyntheticFrame f = a.sample(state, rng);
    cal.apply(f.counts, out, f.saturated);
    EXPECT_EQ(out.field.data(), data);
    for (std::size_t k = 0; k < a.size(); ++k) {
      EXPECT_EQ(out.valid[k], 1);
      worst = std::max(worst, (out.field.col(static_cast<Eigen::Index>(k)) -
                               f.ideal.field.col(static_cast<Eigen::Index>(k))).norm());
    }
  }
  EXPECT_LT(worst, 0.3e-6);  // quantisation (1 LSB = 0.15 uT) and calibration error

  // A RawFrame without sensor 2, and one saturated sensor.
  const sim::SyntheticFrame f = a.sample(state, rng, 7);
  RawFrame raw = to_raw_frame(f, a.geometry);
  raw.sensor_map &= ~(SensorMap{1} << 2);
  raw.num_sensors = static_cast<std::uint16_t>(a.size() - 1);
  std::size_t c = 0;
  for (std::size_t k = 0; k < a.size(); ++k) {
    if (k == 2) continue;
    for (std::size_t i = 0; i < 3; ++i) raw.counts[3 * c + i] = f.counts[3 * k + i];
    ++c;
  }
  raw.counts[3 * 4] = 8191;  // column 4 is sensor 5
  cal.apply(raw, out);
  EXPECT_EQ(out.field.data(), data);
  for (std::size_t k = 0; k < a.size(); ++k) EXPECT_EQ(out.valid[k], (k == 2 || k == 5) ? 0 : 1) << k;
  EXPECT_LT((out.field.col(0) - f.ideal.field.col(0)).norm(), 0.3e-6);
}

TEST(Calibration, ReportsProgressOnceAStepInOrderAndLeavesTheResultAlone) {
  const sim::SyntheticArray a = device();
  const CalibrationSet set = record(a, 600, 5);
  CalibrationOptions o = known_b0();
  std::vector<CalibrationProgress> seen;
  o.progress = [&](const CalibrationProgress& p) { seen.push_back(p); };
  const Calibration with = calibrate(set, o);
  const Calibration without = calibrate(set, known_b0());
  ASSERT_EQ(seen.size(), 15u) << "8 ellipsoids and 7 rotations";
  for (std::size_t i = 0; i < seen.size(); ++i) {
    EXPECT_EQ(seen[i].done, i + 1);
    EXPECT_EQ(seen[i].total, 15u);
    EXPECT_EQ(seen[i].stage, i < 8 ? 1 : 2) << i;
  }
  EXPECT_EQ(with.summary, without.summary);
  for (std::size_t k = 0; k < a.size(); ++k) EXPECT_EQ(with.sensors[k].offset, without.sensors[k].offset) << k;

  // A rejected sensor still counts as a step: the display reaches its end.
  CalibrationSet stuck = set;
  for (std::size_t n = 0; n < stuck.readings(); ++n) stuck.counts[3 * stuck.num_sensors * n + 3 * 3 + 1] = 42;
  seen.clear();
  (void)calibrate(stuck, o);
  ASSERT_FALSE(seen.empty());
  EXPECT_EQ(seen.back().done, 15u);
}

TEST(Calibration, StuckAxisInTheSetRejectsThatSensorWithAReason) {
  const sim::SyntheticArray a = device(15);
  CalibrationSet set = record(a, 600, 9);
  for (std::size_t n = 0; n < set.readings(); ++n) set.counts[3 * set.num_sensors * n + 3 * 3 + 1] = 42;
  const Calibration cal = calibrate(set, known_b0());
  EXPECT_FALSE(cal.accepted);
  EXPECT_FALSE(cal.sensors[3].accepted);
  ASSERT_FALSE(cal.sensors[3].reasons.empty());
  std::printf("stuck axis: %s\n", cal.sensors[3].reasons.front().c_str());
  for (std::size_t k = 0; k < a.size(); ++k)
    if (k != 3) {
      EXPECT_TRUE(cal.sensors[k].accepted) << k << cal.summary;
    }
}

TEST(Calibration, ConsistencyFlagsAStuckAxisInALaterRecording) {
  const sim::SyntheticArray a = device(16);
  const CalibrationOptions o = known_b0();
  const Calibration cal = calibrate(record(a, 800, 10), o);
  ASSERT_TRUE(cal.accepted) << cal.summary;
  CalibrationSet later = record(a, 300, 11);
  const ConsistencyReport good = consistency(cal, later, o);
  EXPECT_FALSE(good.any_alert()) << good.message;
  for (std::size_t n = 0; n < later.readings(); ++n) later.counts[3 * later.num_sensors * n + 3 * 6 + 2] = -100;
  const ConsistencyReport bad = consistency(cal, later, o);
  for (std::size_t k = 0; k < a.size(); ++k) EXPECT_EQ(bad.alert[k], k == 6 ? 1 : 0) << k << bad.message;
  EXPECT_NE(bad.message.find("sensor 6"), std::string::npos);
  std::printf("stuck axis: E_6 rms %.2f uT, others <= %.2f uT\n", bad.rms_ut[6], good.rms_ut[0]);
}

TEST(Calibration, ConsistencyFlagsASensorAtTheWrongPositionNearAMagnet) {
  sim::SyntheticArray a = device(17);
  a.errors[4].position_error = Eigen::Vector3d(0.06, 0.0, 0.0);  // 60 mm off
  const CalibrationOptions o = known_b0();
  const Calibration cal = calibrate(record(a, 800, 12), o);  // homogeneous: the position does not matter
  ASSERT_TRUE(cal.accepted) << cal.summary;
  // A magnet (0.05 A m^2) 15 cm from the array centre: 3 uT, a gradient of about 60 uT/m.
  const Dipole magnet{Eigen::Vector3d(0.0, 0.0, 0.15), Eigen::Vector3d(0.0, 0.0, 0.05)};
  sim::SyntheticArray moved = a;
  const ConsistencyReport rep = consistency(cal, record(moved, 400, 13, &magnet), o);
  std::printf("wrong position:");
  for (const double r : rep.rms_ut) std::printf(" %.2f", r);
  std::printf(" uT (threshold %.2f)\n", rep.threshold_ut);
  for (std::size_t k = 0; k < a.size(); ++k) EXPECT_EQ(rep.alert[k], k == 4 ? 1 : 0) << k << rep.message;
}

TEST(Calibration, PoorCoverageIsRejected) {
  const sim::SyntheticArray a = device(18);
  const Calibration cal = calibrate(record(a, 600, 14, nullptr, Eigen::Vector3d::UnitZ()), known_b0());
  EXPECT_FALSE(cal.accepted);
  bool said = false;
  for (const auto& r : cal.reasons) said = said || r.find("coverage") != std::string::npos || r.find("ellipsoid") != std::string::npos;
  EXPECT_TRUE(said) << cal.summary;
}

TEST(Calibration, SaturatedReadingsAreCountedAndDropped) {
  const sim::SyntheticArray a = device(19);
  CalibrationSet set = record(a, 600, 15);
  for (std::size_t n = 0; n < 40; ++n) set.counts[3 * set.num_sensors * n + 3 * 2] = 8191;
  const Calibration cal = calibrate(set, known_b0());
  EXPECT_EQ(cal.sensors[2].saturated, 40u);
  EXPECT_EQ(cal.sensors[2].samples, 560u);
  EXPECT_TRUE(cal.accepted) << cal.summary;
}

TEST(Calibration, BadInputGivesAClearError) {
  const sim::SyntheticArray a = device(20);
  const CalibrationSet few = record(a, 8, 16);
  try {
    (void)calibrate(few);
    FAIL() << "no error for 8 readings";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("fewer than"), std::string::npos) << e.what();
  }
  CalibrationSet same = record(a, 1, 17);
  same.saturated.clear();
  for (int i = 0; i < 200; ++i) same.counts.insert(same.counts.end(), same.counts.begin(), same.counts.begin() + 24);
  try {
    (void)calibrate(same);
    FAIL() << "no error for identical readings";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("identical"), std::string::npos) << e.what();
  }
  CalibrationSet ok = record(a, 50, 18);
  {
    const Calibration short_set = calibrate(ok, known_b0());  // 50 < min_samples: a reason, not an error
    EXPECT_FALSE(short_set.accepted);
    ASSERT_GE(short_set.reasons.size(), 2u);
    EXPECT_NE(short_set.reasons[1].find("too few"), std::string::npos) << short_set.summary;
  }
  CalibrationOptions o;
  o.field_magnitude_ut = std::numeric_limits<double>::infinity();
  std::string why;
  EXPECT_FALSE(o.IsValid(&why));
  EXPECT_NE(why.find("field_magnitude_ut"), std::string::npos);
  EXPECT_THROW((void)calibrate(ok, o), Error);
  ok.lsb_per_ut = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW((void)calibrate(ok), Error);
  ok.lsb_per_ut = 6.6;
  ok.counts.pop_back();
  EXPECT_THROW((void)calibrate(ok), Error);
  CalibrationSet empty;
  EXPECT_THROW((void)calibrate(empty), Error);
  EXPECT_THROW(ok.add(std::vector<std::int16_t>(5)), Error);
  // One sensor whose readings never change: a reason, not an exception.
  CalibrationSet dead = record(a, 300, 19);
  for (std::size_t n = 0; n < dead.readings(); ++n)
    for (std::size_t i = 0; i < 3; ++i) dead.counts[3 * dead.num_sensors * n + 3 * 7 + i] = 17;
  const Calibration cal = calibrate(dead, known_b0());
  EXPECT_FALSE(cal.sensors[7].accepted);
  ASSERT_FALSE(cal.sensors[7].reasons.empty());
  EXPECT_NE(cal.sensors[7].reasons.front().find("identical"), std::string::npos);
}

TEST(Calibration, NominalOrientationsGiveTheArrayFrameAndCatchAWrongMounting) {
  sim::SyntheticArray a = device(22);
  // Sensor 6 really sits turned by 90 deg about z; the nominal geometry (all identity) says otherwise.
  a.geometry.sensors[6].orientation = Eigen::AngleAxisd(std::numbers::pi / 2, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  const CalibrationSet set = record(a, 800, 21);
  CalibrationOptions o = known_b0();
  for (std::size_t k = 0; k < a.size(); ++k) o.nominal_orientations.push_back(Eigen::Matrix3d::Identity());
  const Calibration cal = calibrate(set, o);
  EXPECT_FALSE(cal.accepted);
  EXPECT_FALSE(cal.sensors[6].accepted);
  EXPECT_NEAR(cal.sensors[6].mounting_deg, 90.0, 8.0);  // plus the mounting errors (up to 3 deg per component)
  for (std::size_t k = 0; k < a.size(); ++k) {
    if (k != 6) {
      EXPECT_TRUE(cal.sensors[k].accepted) << k << cal.summary;
      EXPECT_LT(cal.sensors[k].mounting_deg, 10.0);
    }
  }
  EXPECT_EQ(cal.reference_orientation, Eigen::Matrix3d::Identity());
  // With the right geometry it is accepted, and the alignment still recovers R0^T R6 (the 90 deg included).
  o.nominal_orientations[6] = a.geometry.sensors[6].orientation;
  const Calibration good = calibrate(set, o);
  EXPECT_TRUE(good.accepted) << good.summary;
  EXPECT_LT(Eigen::AngleAxisd(good.sensors[6].R.transpose() * a.R(0).transpose() * a.R(6)).angle() / kDeg, 0.05);
  o.nominal_orientations.pop_back();
  EXPECT_THROW((void)calibrate(set, o), Error);
}

TEST(Calibration, EulerAnglesDescribeTheRotation) {
  const sim::SyntheticArray a = device(21);
  const Calibration cal = calibrate(record(a, 500, 20), known_b0());
  for (const auto& s : cal.sensors) {
    const Eigen::Vector3d e = s.euler_deg * kDeg;
    const Eigen::Matrix3d r = (Eigen::AngleAxisd(e(2), Eigen::Vector3d::UnitZ()) *
                               Eigen::AngleAxisd(e(1), Eigen::Vector3d::UnitY()) *
                               Eigen::AngleAxisd(e(0), Eigen::Vector3d::UnitX()))
                                  .toRotationMatrix();
    EXPECT_LT((r - s.R).norm(), 1e-9);
  }
}

}  // namespace
}  // namespace magtrack
