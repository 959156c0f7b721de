// Synthetic sensor model: determinism, noise statistics, quantisation and saturation, the exact inverse
// relation with the calibration of paper Eq. 2/3, scenes, and the cylinder magnet's convergence to the
// point dipole.
#include "magtrack/sim.hpp"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <Eigen/LU>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <utility>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/geometry.hpp"

namespace magtrack::sim {
namespace {

Eigen::Vector3d counts_of(const SyntheticFrame& f, std::size_t k) {
  return Eigen::Vector3d(f.counts[3 * k], f.counts[3 * k + 1], f.counts[3 * k + 2]);
}

TEST(Rng, DeterministicAndPlausible) {
  Rng a(1), b(1), c(2);
  for (int i = 0; i < 100; ++i) {
    const double x = a.normal();
    EXPECT_EQ(x, b.normal());
    (void)c;
  }
  // The first mt19937_64 output for seed 5489 is fixed by the standard; our uniform uses its top 53 bits.
  Rng d(5489);
  EXPECT_EQ(d.uniform(), static_cast<double>(14514284786278117030ull >> 11) * 0x1.0p-53);
  // Mean and variance of N(0, 1) over 1e5 draws: 5-sigma bounds (std of the mean 1/sqrt(n); of the
  // sample variance sqrt(2/n)).
  Rng e(3);
  const int n = 100000;
  double s = 0, s2 = 0;
  for (int i = 0; i < n; ++i) {
    const double x = e.normal();
    s += x;
    s2 += x * x;
  }
  EXPECT_LT(std::abs(s / n), 5.0 / std::sqrt(n));
  EXPECT_LT(std::abs(s2 / n - 1.0), 5.0 * std::sqrt(2.0 / n));
}

TEST(Magnet, DefaultMomentFromRemanence) {
  // |m| = Br V / mu0, V = pi (1 mm)^2 0.5 mm = 1.5708e-9 m^3 -> 1.625 mA m^2.
  const double v = std::numbers::pi * 1e-6 * 0.5e-3;
  EXPECT_NEAR(default_magnet_moment(), 1.3 * v / (4e-7 * std::numbers::pi), 1e-15);
  EXPECT_NEAR(default_magnet_moment(), 1.625e-3, 1e-6);
}

TEST(SyntheticArray, DeterministicFromSeed) {
  const auto make = [](std::uint64_t noise_seed) {
    return SyntheticStream(SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 11),
                           Scene::paper_rotating(), noise_seed);
  };
  SyntheticStream a = make(5), b = make(5), c = make(6);
  bool any_difference = false;
  for (int i = 0; i < 50; ++i) {
    const SyntheticFrame fa = a.next(), fb = b.next(), fc = c.next();
    EXPECT_EQ(fa.counts, fb.counts);
    EXPECT_EQ(fa.saturated, fb.saturated);
    EXPECT_EQ(fa.ideal.field, fb.ideal.field);
    EXPECT_EQ(fa.sequence, static_cast<std::uint64_t>(i));
    EXPECT_DOUBLE_EQ(fa.time, i / 100.0);
    any_difference = any_difference || fa.counts != fc.counts;
  }
  EXPECT_TRUE(any_difference);
  // The error model is a function of its seed too.
  const SyntheticArray x = SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 11);
  const SyntheticArray y = SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 11);
  const SyntheticArray z = SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 12);
  for (std::size_t k = 0; k < x.size(); ++k) {
    EXPECT_EQ(x.T(k), y.T(k));
    EXPECT_EQ(x.O(k), y.O(k));
    EXPECT_NE(x.O(k), z.O(k));
  }
}

TEST(SyntheticArray, RandomErrorsHaveTheRequestedSize) {
  const SyntheticArray a = SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 1);
  const double deg = std::numbers::pi / 180.0;
  for (const SensorErrorModel& e : a.errors) {
    EXPECT_LT(e.offset.cwiseAbs().maxCoeff(), 5 * 300e-9);
    EXPECT_LT((e.gain - Eigen::Vector3d::Ones()).cwiseAbs().maxCoeff(), 5 * 0.03);
    EXPECT_LE(e.non_orthogonality.cwiseAbs().maxCoeff(), 1.0 * deg);
    EXPECT_LE(e.mounting_rotation.cwiseAbs().maxCoeff(), 2.0 * deg);
    EXPECT_EQ(e.position_error, Eigen::Vector3d::Zero());
    EXPECT_EQ(e.gain_tempco, 0.023e-2);
  }
  // The calibration matrices have the documented shape.
  for (std::size_t k = 0; k < a.size(); ++k) {
    const Eigen::Matrix3d t = a.T(k);
    EXPECT_EQ(t(0, 1), 0.0);
    EXPECT_EQ(t(0, 2), 0.0);
    EXPECT_EQ(t(1, 2), 0.0);
    // Near 1 / sensitivity on the diagonal (tesla per count).
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(t(i, i) * 6.6e6, 1.0, 0.2);
    const Eigen::Matrix3d r = a.R(k);
    EXPECT_LT((r.transpose() * r - Eigen::Matrix3d::Identity()).norm(), 1e-14);
    EXPECT_NEAR(r.determinant(), 1.0, 1e-14);
  }
}

TEST(SyntheticArray, NoiseStatisticsMatchSigma) {
  // Ideal frame minus truth is the white noise: per channel the sample variance s^2 obeys
  // (n-1) s^2 / sigma^2 ~ chi^2(n-1), so s/sigma = 1 +- z / sqrt(2 (n-1)) for large n. With z = 5 the
  // test fails by chance with probability < 1e-5 per channel (deterministic anyway for the fixed seed).
  SyntheticArray a = SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 2);
  a.noise_sigma = Eigen::Vector3d(0.15e-6, 0.2e-6, 0.1e-6);
  // Identity mounting so that array axes are sensor axes (per-axis sigmas are in sensor axes).
  for (SensorErrorModel& e : a.errors) e.mounting_rotation.setZero();
  const Scene scene = Scene::paper_circle();
  Rng rng(77);
  const int n = 4000;
  const std::size_t k_count = a.size();
  std::vector<Eigen::Vector3d> sum(k_count, Eigen::Vector3d::Zero()), sum2(k_count, Eigen::Vector3d::Zero());
  for (int i = 0; i < n; ++i) {
    const SyntheticFrame f = a.sample(scene.at(i * 0.01), rng);
    for (std::size_t k = 0; k < k_count; ++k) {
      const Eigen::Vector3d e = f.ideal.field.col(static_cast<Eigen::Index>(k)) - f.truth.col(static_cast<Eigen::Index>(k));
      sum[k] += e;
      sum2[k] += e.cwiseProduct(e);
    }
  }
  const double z = 5.0;
  for (std::size_t k = 0; k < k_count; ++k)
    for (int i = 0; i < 3; ++i) {
      const double mean = sum[k][i] / n;
      const double var = (sum2[k][i] - n * mean * mean) / (n - 1);
      const double sigma = a.noise_sigma[i];
      EXPECT_NEAR(std::sqrt(var) / sigma, 1.0, z / std::sqrt(2.0 * (n - 1))) << "sensor " << k << " axis " << i;
      EXPECT_LT(std::abs(mean), z * sigma / std::sqrt(n)) << "sensor " << k << " axis " << i;
    }
}

TEST(SyntheticArray, QuantisationOfIdealSensors) {
  SyntheticArray a(SensorArray::paper_3_plus_5());
  a.noise_sigma.setZero();
  Scene scene;
  const Eigen::Vector3d b(123.4567e-6, -45.678e-6, 0.02e-6);
  scene.background = BackgroundField::constant(b);
  Rng rng(1);
  for (Range r : {Range::k500uT, Range::k200uT}) {
    a.range = r;
    const SyntheticFrame f = a.sample(scene.at(0), rng);
    for (std::size_t k = 0; k < a.size(); ++k) {
      for (int i = 0; i < 3; ++i)
        EXPECT_EQ(f.counts[3 * k + static_cast<std::size_t>(i)], static_cast<std::int16_t>(std::lround(b[i] * sensitivity(r))));
      EXPECT_EQ(f.saturated[k], 0);
      // Calibrated back: within half a count.
      EXPECT_LT((counts_of(f, k) / sensitivity(r) - b).cwiseAbs().maxCoeff(), 0.5 / sensitivity(r) + 1e-18);
    }
    EXPECT_EQ(f.ideal.field.col(0), b);
  }
  EXPECT_EQ(sensitivity(Range::k200uT), 13.2e6);
  EXPECT_EQ(sensitivity(Range::k500uT), 6.6e6);
}

TEST(SyntheticArray, SaturationAtFullScaleAndCountRange) {
  SyntheticArray a(SensorArray::paper_3_plus_5());
  a.noise_sigma.setZero();
  Scene scene;
  scene.background = BackgroundField::constant(Eigen::Vector3d(600e-6, -250e-6, 100e-6));
  Rng rng(1);
  a.range = Range::k500uT;
  SyntheticFrame f = a.sample(scene.at(0), rng);
  EXPECT_EQ(f.counts[0], 3300);   // clipped at +500 uT
  EXPECT_EQ(f.counts[1], -1650);  // -250 uT in range
  EXPECT_EQ(f.counts[2], 660);
  EXPECT_EQ(f.saturated[0], 0b001);
  a.range = Range::k200uT;
  f = a.sample(scene.at(0), rng);
  EXPECT_EQ(f.counts[0], 2640);
  EXPECT_EQ(f.counts[1], -2640);
  EXPECT_EQ(f.counts[2], 1320);
  EXPECT_EQ(f.saturated[0], 0b011);
  // The ideal frame is not clipped.
  EXPECT_EQ(f.ideal.field(0, 0), 600e-6);
  // A huge offset pushes the counts out of the 14-bit range: clamped and flagged.
  a.errors[1].offset = Eigen::Vector3d(1e-3, -1e-3, 0);
  f = a.sample(scene.at(0), rng);
  EXPECT_EQ(f.counts[3], kCountMax);
  EXPECT_EQ(f.counts[4], kCountMin);
  EXPECT_EQ(f.saturated[1], 0b011);
}

TEST(SyntheticArray, ExactCalibrationInvertsTheRawCounts) {
  // Apply B = R T (V - O) with the generated T, O, R: recovers the ideal frame (truth + noise) within
  // the quantisation (|V error| <= 0.5 count per axis, so |B error| <= |T|_2 * 0.5 sqrt 3), and the
  // truth within that plus 6 sigma of noise per axis.
  SensorErrorOptions opt;
  opt.offset_sigma = 2e-6;  // larger than typical, to exercise the offset path
  opt.position_sigma = 0.2e-3;
  for (const double temperature : {25.0, 40.0, 5.0}) {
    SyntheticArray a = SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 31, opt);
    a.temperature_c = temperature;
    const Scene scene = Scene::paper_rotating();
    Rng rng(8);
    for (int i = 0; i < 200; ++i) {
      const SyntheticFrame f = a.sample(scene.at(i * 0.1), rng, static_cast<std::uint64_t>(i));
      EXPECT_EQ(f.ideal.temperature_c, temperature);
      for (std::size_t k = 0; k < a.size(); ++k) {
        ASSERT_EQ(f.saturated[k], 0);
        const auto c = static_cast<Eigen::Index>(k);
        const Eigen::Matrix3d t = a.T(k);
        const Eigen::Vector3d b = a.R(k) * t * (counts_of(f, k) - a.O(k));
        const Eigen::JacobiSVD<Eigen::Matrix3d> svd(t);
        const double q = svd.singularValues()[0] * 0.5 * std::sqrt(3.0);
        EXPECT_LE((b - f.ideal.field.col(c)).norm(), q * (1 + 1e-9)) << "frame " << i << " sensor " << k;
        EXPECT_LE((b - f.truth.col(c)).norm(), q + 6.0 * std::sqrt(3.0) * 0.15e-6);
      }
    }
  }
  // The model really depends on temperature as documented.
  SyntheticArray a = SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 31, opt);
  const Eigen::Matrix3d t25 = a.T(0);
  const Eigen::Vector3d off25 = a.errors[0].offset_at(25.0);
  a.temperature_c = 35.0;
  EXPECT_LT((a.T(0) * (1.0 + 10 * 0.023e-2) - t25).norm(), 1e-15 * t25.norm());
  EXPECT_LT((a.errors[0].offset_at(35.0) - off25 - 10 * a.errors[0].offset_tempco).norm(), 1e-20);
  // True geometry carries the position and mounting errors.
  const SensorArray g = a.true_geometry();
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(g.sensors[k].position, a.geometry.sensors[k].position + a.errors[k].position_error);
    EXPECT_EQ(g.sensors[k].orientation, a.R(k));
  }
}

TEST(Scene, PaperCircleGeometry) {
  const MagnetTrajectory c = MagnetTrajectory::circle(10e-3, 26e-3, 8.0);
  for (int i = 0; i <= 64; ++i) {
    const double t = i * 0.125;
    const Dipole d = c.at(t);
    EXPECT_NEAR(d.position.head<2>().norm(), 10e-3, 1e-15);
    EXPECT_NEAR(d.position.z(), 26e-3, 1e-15);
    EXPECT_NEAR(d.moment.norm(), default_magnet_moment(), 1e-15);
    EXPECT_NEAR(d.moment.z(), 0.0, 1e-18);
    // Radial: the moment is parallel to the horizontal position and points outwards.
    const Eigen::Vector3d radial(d.position.x(), d.position.y(), 0.0);
    EXPECT_NEAR(d.moment.normalized().dot(radial.normalized()), 1.0, 1e-14);
    const double angle = 2.0 * std::numbers::pi * t / 8.0;
    EXPECT_NEAR(d.position.x(), 10e-3 * std::cos(angle), 1e-15);
    EXPECT_NEAR(d.position.y(), 10e-3 * std::sin(angle), 1e-15);
  }
  // The paper's scene does not saturate the 500 uT range anywhere on the circle, at either height.
  const SyntheticArray a(SensorArray::paper_3_plus_5());
  for (const double h : {26e-3, 29e-3}) {
    const Scene s = Scene::paper_circle(h);
    Rng rng(1);
    for (int i = 0; i < 100; ++i) {
      const SyntheticFrame f = a.sample(s.at(i * 0.1), rng);
      for (const std::uint8_t sat : f.saturated) EXPECT_EQ(sat, 0);
    }
  }
}

TEST(Scene, ZSweepAndRandomMotion) {
  const MagnetTrajectory z = MagnetTrajectory::z_sweep(20e-3, 60e-3, 10.0, Eigen::Vector3d(0, 0, 2));
  EXPECT_EQ(z.at(-1).position, Eigen::Vector3d(0, 0, 20e-3));
  EXPECT_NEAR(z.at(5).position.z(), 40e-3, 1e-15);
  EXPECT_EQ(z.at(11).position, Eigen::Vector3d(0, 0, 60e-3));
  EXPECT_NEAR((z.at(3).moment - Eigen::Vector3d(0, 0, default_magnet_moment())).norm(), 0.0, 1e-18);

  const Eigen::Vector3d lo(-10e-3, -5e-3, 25e-3), hi(10e-3, 5e-3, 40e-3);
  const MagnetTrajectory r = MagnetTrajectory::random_smooth(lo, hi, 4, 0.5);
  const MagnetTrajectory r2 = MagnetTrajectory::random_smooth(lo, hi, 4, 0.5);
  Eigen::Vector3d prev = r.at(0).position;
  Eigen::Vector3d span_lo = prev, span_hi = prev;
  for (int i = 1; i <= 6000; ++i) {
    const double t = i * 0.01;
    const Dipole d = r.at(t);
    EXPECT_EQ(d.position, r2.at(t).position);
    EXPECT_TRUE((d.position.array() >= lo.array()).all() && (d.position.array() <= hi.array()).all());
    EXPECT_NEAR(d.moment.norm(), default_magnet_moment(), 1e-15);
    // Smooth: speed bounded by 2 pi f_max * half-width per axis.
    EXPECT_LE((d.position - prev).norm(), 0.01 * 2 * std::numbers::pi * 0.5 * (hi - lo).norm() / 2 + 1e-15);
    prev = d.position;
    span_lo = span_lo.cwiseMin(d.position);
    span_hi = span_hi.cwiseMax(d.position);
  }
  // It explores a good part of the box.
  EXPECT_TRUE(((span_hi - span_lo).array() > 0.4 * (hi - lo).array()).all());
}

TEST(Scene, RotatingBackgroundKeepsItsMagnitude) {
  const Eigen::Vector3d world(5e-6, 20e-6, -42e-6);
  const double period = 20.0;
  const BackgroundField b = BackgroundField::rotating_array(world, period, 1.0);
  double min_y = 1.0, max_y = -1.0;
  for (int i = 0; i <= 400; ++i) {
    const double t = i * 0.05;
    const Eigen::Vector3d v = b.at(t);
    EXPECT_NEAR(v.norm(), world.norm(), 1e-15 * world.norm());
    EXPECT_NEAR(v.x(), world.x(), 1e-18);  // rotation about x leaves x alone
    min_y = std::min(min_y, v.y());
    max_y = std::max(max_y, v.y());
  }
  // One full turn out (y, z sweep the full circle) and back.
  const double yz = world.tail<2>().norm();
  EXPECT_NEAR(min_y, -yz, 0.01 * yz);
  EXPECT_NEAR(max_y, yz, 0.01 * yz);
  EXPECT_LT((b.at(0) - world).norm(), 1e-18);
  EXPECT_LT((b.at(period / 2) - world).norm(), 1e-15 * world.norm());  // one full turn
  EXPECT_LT((b.at(period) - world).norm(), 1e-15 * world.norm());
  // At a quarter period the array has turned by pi: (x, -y, -z).
  EXPECT_LT((b.at(period / 4) - Eigen::Vector3d(world.x(), -world.y(), -world.z())).norm(), 1e-14 * world.norm());
  // The scene: the magnets move with the array, so only the background changes.
  const Scene s = Scene::paper_rotating();
  EXPECT_EQ(s.at(3.0).dipoles[0].position, Scene::paper_circle(29e-3).at(3.0).dipoles[0].position);
}

TEST(Scene, SeveralMagnetsSuperpose) {
  Scene s;
  Dipole d1, d2;
  d1.position = Eigen::Vector3d(0, 0, 30e-3);
  d1.moment = Eigen::Vector3d(1e-3, 0, 0);
  d2.position = Eigen::Vector3d(5e-3, 0, 35e-3);
  d2.moment = Eigen::Vector3d(0, 0, -1e-3);
  s.magnets.push_back({MagnetTrajectory::fixed(d1), MagnetShape::point_dipole()});
  s.magnets.push_back({MagnetTrajectory::fixed(d2), MagnetShape::point_dipole()});
  s.background = BackgroundField::constant(Eigen::Vector3d(1e-6, 2e-6, 3e-6));
  const SceneState st = s.at(1.0);
  ASSERT_EQ(st.dipoles.size(), 2u);
  const Eigen::Vector3d p(1e-3, 2e-3, 16e-3);
  const Eigen::Vector3d expect = dipole_field(p, d1) + dipole_field(p, d2) + Eigen::Vector3d(1e-6, 2e-6, 3e-6);
  EXPECT_LT((st.field_at(p) - expect).norm(), 1e-18);
}

TEST(CylinderMagnet, QuadratureConverges) {
  Dipole m;
  m.position = Eigen::Vector3d(1e-3, 0, 26e-3);
  m.moment = default_magnet_moment() * Eigen::Vector3d(1, 0.3, -0.2).normalized();
  for (const double dist : {3e-3, 10e-3, 30e-3}) {
    const Eigen::Vector3d p = m.position + dist * Eigen::Vector3d(0.3, -0.5, -0.8).normalized();
    const Eigen::Vector3d fine = cylinder_field(p, m, 2e-3, 0.5e-3, 64, 256);
    const Eigen::Vector3d dflt = cylinder_field(p, m, 2e-3, 0.5e-3);
    EXPECT_LT((dflt - fine).norm(), 1e-12 * fine.norm()) << dist;
  }
}

TEST(CylinderMagnet, ConvergesToTheDipoleLikeRadiusSquared) {
  // The centred cylinder has no quadrupole; its first correction to the dipole is the octupole, so the
  // relative difference falls like (a/r)^2: doubling r divides it by 4.
  Dipole m;
  m.position = Eigen::Vector3d(0, 0, 26e-3);
  m.moment = default_magnet_moment() * Eigen::Vector3d(0.2, 0.1, 1).normalized();
  const Eigen::Vector3d dir = Eigen::Vector3d(0.5, -0.3, -1).normalized();
  const double a = 1e-3;
  std::vector<double> rel;
  for (double r = 10 * a; r <= 321 * a; r *= 2) {
    const Eigen::Vector3d p = m.position + r * dir;
    const Eigen::Vector3d bc = magnet_field(p, m, MagnetShape::cylinder());
    const Eigen::Vector3d bd = magnet_field(p, m, MagnetShape::point_dipole());
    rel.push_back((bc - bd).norm() / bd.norm());
  }
  for (std::size_t i = 1; i < rel.size(); ++i) EXPECT_NEAR(rel[i - 1] / rel[i], 4.0, 0.25) << i;
  EXPECT_GT(rel.front(), 1e-3);   // at 10 radii the point-dipole model error is measurable
  EXPECT_LT(rel.back(), 1e-5);
}

TEST(CylinderMagnet, OnAxisMatchesClosedForm) {
  // On the axis of a uniformly magnetised cylinder (radius a, length L, centre at 0), outside it:
  // B_z(z) = (Br/2) [ (z + L/2)/sqrt((z + L/2)^2 + a^2) - (z - L/2)/sqrt((z - L/2)^2 + a^2) ].
  const double a = 1e-3, len = 0.5e-3, br = 1.3;
  Dipole m;
  m.moment = Eigen::Vector3d(0, 0, cylinder_moment(2 * a, len, br));
  for (const double z : {0.5e-3, 1e-3, 3e-3, 10e-3}) {
    const double expect = 0.5 * br * ((z + len / 2) / std::hypot(z + len / 2, a) - (z - len / 2) / std::hypot(z - len / 2, a));
    const Eigen::Vector3d b = cylinder_field(Eigen::Vector3d(0, 0, z), m, 2 * a, len, 64, 64);
    EXPECT_NEAR(b.z(), expect, 1e-9 * std::abs(expect)) << z;
    EXPECT_NEAR(b.head<2>().norm(), 0.0, 1e-12 * std::abs(expect));
  }
}

TEST(SyntheticArray, RawFrameInWireOrder) {
  SensorArray g = SensorArray::paper_3_plus_5();
  std::swap(g.sensors[0], g.sensors[5]);  // ids 5, 1, 2, 3, 4, 0, 6, 7
  g.sensors[7].id = 40;
  SyntheticStream s(SyntheticArray::with_random_errors(g, 3), Scene::paper_circle(), 4);
  SyntheticFrame f;
  for (int i = 0; i < 3; ++i) f = s.next();
  f.sequence = 16390;
  const RawFrame raw = to_raw_frame(f, g, 1234);
  EXPECT_EQ(raw.num_sensors, 8);
  EXPECT_EQ(raw.sensor_map, SensorMap{0xFF} - SensorMap{1u << 7} + (SensorMap{1} << 40));
  EXPECT_EQ(raw.wire_seq, 6);
  EXPECT_EQ(raw.sequence, 16390u);
  EXPECT_EQ(raw.receive_time_ns, 1234u);
  for (std::size_t c = 0; c < 8; ++c) {
    const int k = g.index_of(static_cast<int>(sensor_slot(raw.sensor_map, c)));
    ASSERT_GE(k, 0);
    for (std::size_t i = 0; i < 3; ++i) EXPECT_EQ(raw.count(c, i), f.counts[3 * static_cast<std::size_t>(k) + i]);
  }
}

TEST(SyntheticArray, RejectsBadGeometry) {
  SensorArray g = SensorArray::paper_3_plus_5();
  g.sensors.resize(2);
  EXPECT_THROW(SyntheticArray{g}, Error);
}

}  // namespace
}  // namespace magtrack::sim

namespace magtrack::sim {
namespace {

// The calibration scene of magtrack-fw-sim (--scene tumble): smooth, random, and covering the sphere.
TEST(Scene, TumblingBackgroundIsSmoothRandomAndCoversTheSphere) {
  const Eigen::Vector3d world = kDefaultEarthField.normalized() * 46.5e-6;
  const double dwell = 2.0;
  const BackgroundField b = BackgroundField::tumbling(world, 4, dwell);
  auto angle = [](const Eigen::Matrix3d& a, const Eigen::Matrix3d& c) {
    return Eigen::AngleAxisd(a.transpose() * c).angle();
  };
  // Eased slerp between keyframes at most pi apart: the angular speed never exceeds 1.5 pi / dwell.
  const double max_rate = 1.5 * std::numbers::pi / dwell;
  const double dt = 0.01;
  Eigen::Matrix3d prev = tumbling_attitude(-1.0, 4, dwell);
  std::vector<int> cells(200, 0);
  for (int i = 1; i <= 20000; ++i) {  // 200 s, as a 2000-record recording at 10 Sa/s
    const double t = -1.0 + i * dt;
    const Eigen::Matrix3d a = tumbling_attitude(t, 4, dwell);
    ASSERT_NEAR((a.transpose() * a - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
    ASSERT_NEAR(a.determinant(), 1.0, 1e-12);
    ASSERT_LE(angle(prev, a), max_rate * dt * (1.0 + 1e-9)) << "t = " << t;
    prev = a;
    const Eigen::Vector3d v = b.at(t);
    ASSERT_NEAR(v.norm(), world.norm(), 1e-12 * world.norm());
    // The 200 equal-area cells of the calibration's coverage figure (10 bands in z, 20 sectors).
    const Eigen::Vector3d u = v.normalized();
    const int band = std::min(9, static_cast<int>((u.z() + 1.0) / 2.0 * 10.0));
    const int sector = std::min(19, static_cast<int>((std::atan2(u.y(), u.x()) + std::numbers::pi) / (2 * std::numbers::pi) * 20.0));
    ++cells[static_cast<std::size_t>(band * 20 + sector)];
  }
  // At every keyframe it comes to rest: over 1 ms it turns by a second-order amount only.
  for (int k = -1; k < 5; ++k) {
    const double t = k * dwell;
    EXPECT_LT(angle(tumbling_attitude(t, 4, dwell), tumbling_attitude(t + 1e-3, 4, dwell)), 1e-5);
  }
  // It reaches every part of the sphere (the calibration's gate wants half the cells).
  const auto visited = std::count_if(cells.begin(), cells.end(), [](int c) { return c > 0; });
  EXPECT_GE(visited, 180);
  // Deterministic from its seed, and the seed matters.
  EXPECT_EQ(tumbling_attitude(37.3, 4, dwell), tumbling_attitude(37.3, 4, dwell));
  EXPECT_GT(angle(tumbling_attitude(37.3, 4, dwell), tumbling_attitude(37.3, 5, dwell)), 1e-3);
  EXPECT_THROW(BackgroundField::tumbling(world, 4, 0.0), magtrack::Error);
}

}  // namespace
}  // namespace magtrack::sim
