// Magnet models: Bulirsch's cel against the complete elliptic integrals; the cylinder's closed form
// against two independent numerical integrations (the face-charge quadrature of sim::cylinder_field and
// a Biot-Savart integration of the side's surface current written here); its gradient and moment
// Jacobian against central differences, across the near-axis series; the sphere is a dipole; parsing.
// The fit with a finite magnet: on the paper's 2 mm x 0.5 mm disc on the 10 mm circle at z = 26 mm and
// z = 20 mm (data from the quadrature) the cylinder fit's RMS position error is within 1.1x its
// Cramer-Rao bound, the dipole fit's is not.
#include <gtest/gtest.h>
#include <magtrack/dipole_fit.hpp>
#include <magtrack/magnet_model.hpp>
#include <magtrack/sim.hpp>

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <vector>

namespace magtrack {
namespace {

constexpr double kPi = std::numbers::pi;

// Gauss-Legendre nodes on [-1, 1] (Newton on P_n), for the Biot-Savart integration.
void gauss_legendre(int n, std::vector<double>* x, std::vector<double>* w) {
  x->assign(static_cast<std::size_t>(n), 0.0);
  w->assign(static_cast<std::size_t>(n), 0.0);
  for (int i = 0; i < n; ++i) {
    double z = std::cos(kPi * (i + 0.75) / (n + 0.5)), dp = 1.0;
    for (int it = 0; it < 100; ++it) {
      double p0 = 1.0, p1 = z;
      for (int k = 2; k <= n; ++k) {
        const double p2 = ((2.0 * k - 1.0) * z * p1 - (k - 1.0) * p0) / k;
        p0 = p1;
        p1 = p2;
      }
      dp = n * (z * p1 - p0) / (z * z - 1.0);
      const double dz = p1 / dp;
      z -= dz;
      if (std::abs(dz) < 1e-16) break;
    }
    (*x)[static_cast<std::size_t>(i)] = z;
    (*w)[static_cast<std::size_t>(i)] = 2.0 / ((1.0 - z * z) * dp * dp);
  }
}

// The cylinder's field from its side's surface current K = M phi_hat (A/m), by Biot-Savart:
// B = mu0/(4 pi) int K x (p - q) / |p - q|^3 a dphi dz' (Gauss-Legendre in z', trapezoid in phi).
Eigen::Vector3d biot_savart_cylinder(const Eigen::Vector3d& p, const Dipole& magnet, double diameter, double height) {
  const double a = 0.5 * diameter, b = 0.5 * height;
  const double mn = magnet.moment.norm();
  const Eigen::Vector3d u = magnet.moment / mn;
  const Eigen::Vector3d e1 = u.unitOrthogonal(), e2 = u.cross(e1);
  const double magnetisation = mn / (kPi * a * a * height);
  std::vector<double> x, w;
  gauss_legendre(96, &x, &w);
  constexpr int kPhi = 720;
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double zq = b * x[i];
    for (int j = 0; j < kPhi; ++j) {
      const double phi = 2.0 * kPi * (j + 0.5) / kPhi;
      const Eigen::Vector3d radial = std::cos(phi) * e1 + std::sin(phi) * e2;
      const Eigen::Vector3d tangent = -std::sin(phi) * e1 + std::cos(phi) * e2;
      const Eigen::Vector3d r = p - (magnet.position + a * radial + zq * u);
      sum += (b * w[i]) * (2.0 * kPi / kPhi) * a * tangent.cross(r) / std::pow(r.norm(), 3);
    }
  }
  return kMu0Over4Pi * magnetisation * sum;
}

TEST(BulirschCel, GivesTheCompleteEllipticIntegrals) {
  // K(k) and E(k) for k = 0.8 (kc = 0.6) and k^2 = 0.5 (Abramowitz and Stegun, Table 17.1).
  EXPECT_NEAR(bulirsch_cel(0.6, 1, 1, 1), 1.995302777664729, 1e-14);
  EXPECT_NEAR(bulirsch_cel(0.6, 1, 1, 0.36), 1.276349943169906, 1e-14);
  EXPECT_NEAR(bulirsch_cel(std::sqrt(0.5), 1, 1, 1), 1.854074677301372, 1e-14);
  EXPECT_NEAR(bulirsch_cel(std::sqrt(0.5), 1, 1, 0.5), 1.350643881047675, 1e-14);
  EXPECT_NEAR(bulirsch_cel(1.0, 1, 1, 1), kPi / 2, 1e-15);
  // The third kind, Pi(n, k) = cel(kc, 1 - n, 1, 1): Pi(0.5, k^2 = 0.5) = 2.7012877620953...
  EXPECT_NEAR(bulirsch_cel(std::sqrt(0.5), 0.5, 1, 1), 2.70128776209535, 1e-12);
  EXPECT_TRUE(std::isnan(bulirsch_cel(0.0, 1, 1, 1)));
}

struct Case {
  Eigen::Vector3d point;  // relative to the magnet's centre, in its frame (axis z)
  const char* what;
};

std::vector<Case> cases() {
  return {{{0, 0, 3e-3}, "on the axis"},
          {{1e-9, 0, 2e-3}, "a nanometre off the axis"},
          {{0.05e-3, 0.02e-3, -1.2e-3}, "near the axis (series)"},
          {{0.2e-3, 0.1e-3, 0.8e-3}, "near the series limit"},
          {{2e-3, 0, 0.1e-3}, "beside the rim"},
          {{1.1e-3, 0.0, 0.3e-3}, "just off the rim"},
          {{0.6e-3, 0.3e-3, 0.35e-3}, "above the face"},
          {{-5e-3, 3e-3, 10e-3}, "far"},
          {{0.0, 8e-3, -0.2e-3}, "in the mid plane"}};
}

Dipole tilted_magnet() {
  Dipole m;
  m.position = Eigen::Vector3d(1e-3, -2e-3, 26e-3);
  m.moment = sim::default_magnet_moment() * Eigen::Vector3d(0.3, 0.5, 0.8).normalized();
  return m;
}

// The case's point in the array frame for the tilted magnet (its axis taken as the frame's z).
Eigen::Vector3d place(const Dipole& m, const Eigen::Vector3d& local) {
  const Eigen::Vector3d u = m.moment.normalized();
  const Eigen::Vector3d e1 = u.unitOrthogonal(), e2 = u.cross(e1);
  return m.position + local.x() * e1 + local.y() * e2 + local.z() * u;
}

TEST(CylinderField, ClosedFormMatchesTwoNumericalIntegrations) {
  const Dipole m = tilted_magnet();
  const MagnetModel disc = MagnetModel::cylinder(2e-3, 0.5e-3);
  for (const Case& c : cases()) {
    const Eigen::Vector3d p = place(m, c.point);
    const Eigen::Vector3d closed = magnet_field(p, m, disc);
    const Eigen::Vector3d charges = sim::cylinder_field(p, m, 2e-3, 0.5e-3, 64, 512);
    EXPECT_LT((closed - charges).norm(), 1e-9 * charges.norm()) << c.what;
    if (c.point.head<2>().norm() > 1.05e-3 || std::abs(c.point.z()) > 0.5e-3) {
      // The surface-current integration converges slowly right beside the side wall; elsewhere to 1e-8.
      const Eigen::Vector3d currents = biot_savart_cylinder(p, m, 2e-3, 0.5e-3);
      EXPECT_LT((closed - currents).norm(), 1e-6 * currents.norm()) << c.what;
    }
  }
}

TEST(CylinderField, OnTheAxisIsTheTextbookFormula) {
  // B_z(z) = (mu0 M / 2) [(z + b) / sqrt((z + b)^2 + a^2) - (z - b) / sqrt((z - b)^2 + a^2)]
  const double a = 1e-3, b = 0.25e-3;
  Dipole m;
  m.moment = Eigen::Vector3d(0, 0, 1.6e-3);
  const double mu0_m = 4 * kPi * 1e-7 * 1.6e-3 / (kPi * a * a * 2 * b);
  for (double z : {0.3e-3, 1e-3, 4e-3, 30e-3}) {
    const double expect = 0.5 * mu0_m * ((z + b) / std::hypot(z + b, a) - (z - b) / std::hypot(z - b, a));
    const Eigen::Vector3d bf = magnet_field(Eigen::Vector3d(0, 0, z), m, MagnetModel::cylinder(2 * a, 2 * b));
    // The reference is a difference of two terms near 1: it keeps about 16 - log10(z^2 / a^2) digits.
    EXPECT_NEAR(bf.z(), expect, 1e-15 * std::max(1.0, z * z / (a * a)) * std::abs(expect)) << z;
    EXPECT_EQ(bf.head<2>().norm(), 0.0);
  }
}

TEST(CylinderField, JacobianMatchesCentralDifferences) {
  const Dipole m = tilted_magnet();
  constexpr double c = kMu0Over4Pi;
  for (const Case& cs : cases()) {
    const Eigen::Vector3d d = place(m, cs.point) - m.position;
    Eigen::Vector3d b;
    Eigen::Matrix3d g, dm;
    cylinder_field_jacobian(d, m.moment, 1e-3, 0.25e-3, c, &b, &g, &dm);
    Eigen::Matrix3d gn, dmn;
    for (int i = 0; i < 3; ++i) {
      const double h = 1e-8 * std::max(d.norm(), 1e-3), hm = 1e-6 * m.moment.norm();
      Eigen::Vector3d fp, fm;
      cylinder_field_jacobian(d + h * Eigen::Vector3d::Unit(i), m.moment, 1e-3, 0.25e-3, c, &fp, nullptr, nullptr);
      cylinder_field_jacobian(d - h * Eigen::Vector3d::Unit(i), m.moment, 1e-3, 0.25e-3, c, &fm, nullptr, nullptr);
      gn.col(i) = (fp - fm) / (2 * h);
      cylinder_field_jacobian(d, m.moment + hm * Eigen::Vector3d::Unit(i), 1e-3, 0.25e-3, c, &fp, nullptr, nullptr);
      cylinder_field_jacobian(d, m.moment - hm * Eigen::Vector3d::Unit(i), 1e-3, 0.25e-3, c, &fm, nullptr, nullptr);
      dmn.col(i) = (fp - fm) / (2 * hm);
    }
    EXPECT_LT((g - gn).norm(), 1e-6 * g.norm()) << cs.what;
    EXPECT_LT((dm - dmn).norm(), 1e-6 * dm.norm()) << cs.what;
    // Outside the magnet the gradient of a curl- and divergence-free field is symmetric and traceless.
    EXPECT_LT((g - g.transpose()).norm(), 1e-12 * g.norm()) << cs.what;
    EXPECT_LT(std::abs(g.trace()), 1e-12 * g.norm()) << cs.what;
  }
}

TEST(CylinderField, IsContinuousAcrossTheNearAxisSeries) {
  // The series takes over from the closed form at k^2 = 0.01: on either side the field and gradient agree.
  const double a = 1e-3, b = 0.25e-3, z = 1e-3;
  Dipole m;
  m.moment = Eigen::Vector3d(0, 0, 1.6e-3);
  // k^2 = 4 a rho / (z^2 + (a + rho)^2) = 0.01 near rho = 0.0050 mm here.
  for (double rho : {4.9e-6, 5.1e-6, 5.0e-6}) {
    Eigen::Vector3d b1, b2;
    Eigen::Matrix3d g1, g2, m1, m2;
    cylinder_field_jacobian(Eigen::Vector3d(rho, 0, z), m.moment, a, b, kMu0Over4Pi, &b1, &g1, &m1);
    cylinder_field_jacobian(Eigen::Vector3d(rho * 1.02, 0, z), m.moment, a, b, kMu0Over4Pi, &b2, &g2, &m2);
    // Linear in rho near the axis: a 2 % step moves B_rho and the gradient by about 2 % of their rho terms.
    EXPECT_LT((g1 - g2).norm(), 1e-3 * g1.norm()) << rho;
    EXPECT_LT((b1 - b2).norm(), 1e-3 * b1.norm()) << rho;
  }
}

TEST(MagnetModels, SphereIsExactlyADipoleAndTheCylinderTendsToOne) {
  const Dipole m = tilted_magnet();
  const Eigen::Vector3d p = m.position + Eigen::Vector3d(3e-3, -2e-3, -8e-3);
  EXPECT_EQ((magnet_field(p, m, MagnetModel::sphere(2e-3)) - dipole_field(p, m)).norm(), 0.0);
  const Eigen::Vector3d far = m.position + Eigen::Vector3d(0.3, -0.2, -0.8);
  EXPECT_LT((magnet_field(far, m, MagnetModel::cylinder(2e-3, 0.5e-3)) - dipole_field(far, m)).norm(),
            1e-5 * dipole_field(far, m).norm());
}

TEST(MagnetModels, ParseAndDescribe) {
  MagnetModel mm;
  std::string why;
  ASSERT_TRUE(parse_magnet_model("cylinder:2,0.5", &mm, &why)) << why;
  EXPECT_EQ(mm.shape, MagnetModel::Shape::kCylinder);
  EXPECT_DOUBLE_EQ(mm.diameter, 2e-3);
  EXPECT_DOUBLE_EQ(mm.height, 0.5e-3);
  EXPECT_EQ(mm.describe(), "cylinder:2,0.5");
  ASSERT_TRUE(parse_magnet_model("sphere", &mm, &why));
  EXPECT_EQ(mm.shape, MagnetModel::Shape::kSphere);
  ASSERT_TRUE(parse_magnet_model("sphere:3", &mm, &why));
  EXPECT_DOUBLE_EQ(mm.diameter, 3e-3);
  ASSERT_TRUE(parse_magnet_model("dipole", &mm, &why));
  EXPECT_EQ(mm.shape, MagnetModel::Shape::kPointDipole);
  for (const char* bad : {"cylinder:2", "cylinder:2,-1", "cylinder:a,b", "cylinder:2,0.5,1", "cube", "sphere:0", ""}) {
    EXPECT_FALSE(parse_magnet_model(bad, &mm, &why)) << bad;
    EXPECT_NE(why.find("cylinder:D_mm,H_mm"), std::string::npos) << why;
  }
  EXPECT_TRUE(MagnetModel::cylinder(2e-3, 0.5e-3).contains(Eigen::Vector3d(0.5e-3, 0, 0.1e-3), Eigen::Vector3d::UnitZ()));
  EXPECT_FALSE(MagnetModel::cylinder(2e-3, 0.5e-3).contains(Eigen::Vector3d(0.5e-3, 0, 0.3e-3), Eigen::Vector3d::UnitZ()));
}

// --- The fit with a finite magnet ------------------------------------------------------------------
struct Accuracy {
  double rms_mm = 0.0, bound_mm = 0.0;
  int converged = 0;
};

// The 10 mm circle at `height`, moment radial, the disc's field by the face-charge quadrature plus
// 0.15 uT noise; fitted with `model` from the truth perturbed by 1 mm.
Accuracy circle_accuracy(const MagnetModel& model, double height, int frames, std::uint64_t seed) {
  DipoleFitOptions o;
  o.magnets = {model};
  DipoleFitOptions truth_options = o;
  truth_options.magnets = {MagnetModel::cylinder(2e-3, 0.5e-3)};
  const SensorArray array = SensorArray::paper_3_plus_5();
  DipoleFit fit(array, o);
  DipoleFit bound_fit(array, truth_options);
  sim::MagnetShape shape = sim::MagnetShape::cylinder();
  shape.quadrature = true;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> noise(0.0, o.noise_sigma);
  FieldFrame frame(array.size());
  double err2 = 0.0, bound2 = 0.0;
  Accuracy acc;
  for (int i = 0; i < frames; ++i) {
    const double a = 2.0 * kPi * i / frames;
    DipoleState truth;
    truth.num_dipoles = 1;
    truth.dipoles[0].position = Eigen::Vector3d(10e-3 * std::cos(a), 10e-3 * std::sin(a), height);
    truth.dipoles[0].moment = sim::default_magnet_moment() * Eigen::Vector3d(std::cos(a), std::sin(a), 0.0);
    truth.background = sim::kDefaultEarthField;
    for (std::size_t k = 0; k < array.size(); ++k) {
      Eigen::Vector3d b = truth.background + sim::magnet_field(array.sensors[k].position, truth.dipoles[0], shape);
      for (int j = 0; j < 3; ++j) b[j] += noise(rng);
      frame.field.col(static_cast<Eigen::Index>(k)) = b;
    }
    DipoleState start = truth;
    start.dipoles[0].position += Eigen::Vector3d(1e-3, -0.5e-3, 0.5e-3);
    DipoleFitResult r, bound;
    if (!fit.fit(frame, start, &r)) continue;
    ++acc.converged;
    err2 += (r.dipoles[0].position - truth.dipoles[0].position).squaredNorm();
    EXPECT_TRUE(bound_fit.cramer_rao_bound(truth, &bound));
    bound2 += bound.dipoles[0].sigma_position.squaredNorm();
  }
  acc.rms_mm = 1e3 * std::sqrt(err2 / std::max(acc.converged, 1));
  acc.bound_mm = 1e3 * std::sqrt(bound2 / std::max(acc.converged, 1));
  return acc;
}

TEST(FiniteMagnetFit, CylinderFitReachesTheBoundWhereTheDipoleFitDoesNot) {
  constexpr int kFrames = 600;
  for (double height : {26e-3, 20e-3}) {
    const Accuracy cyl = circle_accuracy(MagnetModel::cylinder(2e-3, 0.5e-3), height, kFrames, 5);
    const Accuracy dip = circle_accuracy(MagnetModel::point_dipole(), height, kFrames, 5);
    std::printf("disc 2 x 0.5 mm on the 10 mm circle at z = %.0f mm: cylinder fit RMS %.4f mm (bound %.4f, ratio %.3f, "
                "%d/%d converged); dipole fit RMS %.4f mm (ratio %.3f)\n",
                height * 1e3, cyl.rms_mm, cyl.bound_mm, cyl.rms_mm / cyl.bound_mm, cyl.converged, kFrames, dip.rms_mm,
                dip.rms_mm / cyl.bound_mm);
    EXPECT_EQ(cyl.converged, kFrames);
    // 600 frames x 3 axes: the RMS/bound ratio of an efficient estimator is 1 within ~2 % (1 sigma).
    EXPECT_LT(cyl.rms_mm / cyl.bound_mm, 1.1);
    EXPECT_GT(dip.rms_mm / cyl.bound_mm, 1.3);
  }
}

TEST(FiniteMagnetFit, RejectsAPoseWithASensorInsideTheMagnet) {
  DipoleFitOptions o;
  o.magnets = {MagnetModel::cylinder(20e-3, 5e-3)};  // a 20 mm disc above the upper board
  o.min_sensor_distance = 0.0;
  const SensorArray array = SensorArray::paper_3_plus_5();
  DipoleFit fit(array, o);
  DipoleState s;
  s.dipoles[0].position = array.sensors[4].position + Eigen::Vector3d(0, 0, 1e-3);
  s.dipoles[0].moment = Eigen::Vector3d(0, 0, 1e-3);
  FieldFrame frame(array.size());
  fit.predict(s, &frame);  // the start is the exact minimum: the fit stays there
  DipoleFitResult r;
  fit.fit(frame, s, &r);
  EXPECT_EQ(r.termination, FitTermination::kDiverged) << r.summary();
  std::string why;
  DipoleFitOptions bad;
  bad.magnets = {MagnetModel::cylinder(0.0, 1e-3)};
  EXPECT_FALSE(bad.IsValid(8, &why));
  EXPECT_NE(why.find("cylinder"), std::string::npos);
  bad.magnets = {MagnetModel::sphere(), MagnetModel::sphere()};
  EXPECT_FALSE(bad.IsValid(8, &why));
}

}  // namespace
}  // namespace magtrack
