// Dipole forward model: hand-computed values, and the analytic Jacobian against Ceres autodiff (exact to
// rounding) and against central finite differences (with a tolerance derived from the truncation and
// rounding error of the difference quotient).
#include "magtrack/dipole_model.hpp"

#include <gtest/gtest.h>

#include <ceres/jet.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>

namespace magtrack {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();

// Portable uniform draw from the fixed-seed engine (std distributions are implementation-defined).
double uniform(std::mt19937_64& g, double lo, double hi) {
  return lo + (hi - lo) * static_cast<double>(g() >> 11) * 0x1.0p-53;
}

Eigen::Vector3d random_unit(std::mt19937_64& g) {
  for (;;) {
    const Eigen::Vector3d v(uniform(g, -1, 1), uniform(g, -1, 1), uniform(g, -1, 1));
    const double n = v.norm();
    if (n > 0.1 && n <= 1.0) return v / n;
  }
}

struct Pose {
  Eigen::Vector3d sensor;
  Dipole dipole;
};

// Magnet within 20 mm of the origin, sensor 5..60 mm away in a random direction, |m| in 0.1..5 mA m^2.
Pose random_pose(std::mt19937_64& g) {
  Pose p;
  p.dipole.position = 20e-3 * uniform(g, 0, 1) * random_unit(g);
  p.dipole.moment = uniform(g, 0.1e-3, 5e-3) * random_unit(g);
  p.sensor = p.dipole.position + uniform(g, 5e-3, 60e-3) * random_unit(g);
  return p;
}

TEST(DipoleField, OnAxisAndEquatorialHandValues) {
  // m = 1.625e-3 A m^2 along z, r = 10 mm: on axis B = 2 * 1e-7 * m / r^3 = 3.25e-4 T along +z;
  // on the equator B = -1e-7 * m / r^3 = -1.625e-4 T (antiparallel to m).
  Dipole d;
  d.position = Eigen::Vector3d(1e-3, -2e-3, 3e-3);
  d.moment = Eigen::Vector3d(0, 0, 1.625e-3);
  const double r = 10e-3;
  const Eigen::Vector3d on_axis = dipole_field(d.position + Eigen::Vector3d(0, 0, r), d);
  const Eigen::Vector3d below = dipole_field(d.position - Eigen::Vector3d(0, 0, r), d);
  const Eigen::Vector3d equator = dipole_field(d.position + Eigen::Vector3d(r, 0, 0), d);
  const Eigen::Vector3d equator2 = dipole_field(d.position + Eigen::Vector3d(0, -r, 0), d);
  const double tol = 1e-14 * 3.25e-4;
  EXPECT_NEAR(on_axis.z(), 3.25e-4, tol);
  EXPECT_NEAR(below.z(), 3.25e-4, tol);
  EXPECT_NEAR(equator.z(), -1.625e-4, tol);
  EXPECT_NEAR(equator2.z(), -1.625e-4, tol);
  for (const Eigen::Vector3d* b : {&on_axis, &below, &equator, &equator2}) {
    EXPECT_NEAR(b->x(), 0.0, tol);
    EXPECT_NEAR(b->y(), 0.0, tol);
  }
  // A general direction: 45 degrees off the axis in the xz plane, by the formula worked by hand:
  // d = r (1, 0, 1)/sqrt2, m.d = m r / sqrt2, B = 1e-7 (3 (m r/sqrt2) d / r^5 - m/r^3)
  //   = 1e-7 m / r^3 ((3/2) (1, 0, 1) - (0, 0, 1)) = 1e-7 m / r^3 (1.5, 0, 0.5).
  const Eigen::Vector3d diag = dipole_field(d.position + r * Eigen::Vector3d(1, 0, 1) / std::sqrt(2.0), d);
  const double unit = 1e-7 * 1.625e-3 / (r * r * r);
  EXPECT_NEAR(diag.x(), 1.5 * unit, tol);
  EXPECT_NEAR(diag.y(), 0.0, tol);
  EXPECT_NEAR(diag.z(), 0.5 * unit, tol);
}

TEST(DipoleField, ScaledKernelMatchesSI) {
  // mm, mA m^2, uT with c = 1e5 is the SI formula rescaled.
  std::mt19937_64 g(7);
  for (int n = 0; n < 100; ++n) {
    const Pose p = random_pose(g);
    const Eigen::Vector3d d_mm = (p.sensor - p.dipole.position) * 1e3;
    const Eigen::Vector3d m_scaled = p.dipole.moment * 1e3;
    double out[3];
    dipole_field_scaled(d_mm.data(), m_scaled.data(), out);
    const Eigen::Vector3d si = dipole_field(p.sensor, p.dipole);
    const Eigen::Vector3d scaled_si = Eigen::Vector3d(out[0], out[1], out[2]) * 1e-6;
    EXPECT_LT((scaled_si - si).norm(), 1e-13 * si.norm()) << n;
  }
}

TEST(DipoleField, JacobianMatchesCeresAutodiff) {
  // Differentiate dipole_field_scaled with ceres::Jet (exact derivatives, to rounding) and convert:
  // dB/dd in uT/mm = 1e-3 T/m, dB/dm in uT/(mA m^2) = 1e-3 T/(A m^2); d(magnet)/ = -d/dd.
  using J = ceres::Jet<double, 6>;
  std::mt19937_64 g(20240611);
  for (int n = 0; n < 200; ++n) {
    const Pose p = random_pose(g);
    const Eigen::Vector3d d_mm = (p.sensor - p.dipole.position) * 1e3;
    const Eigen::Vector3d m_scaled = p.dipole.moment * 1e3;
    J d[3], m[3], out[3];
    for (int i = 0; i < 3; ++i) {
      d[i] = J(d_mm[i], i);
      m[i] = J(m_scaled[i], 3 + i);
    }
    dipole_field_scaled(d, m, out);
    Eigen::Matrix3d ad_position, ad_moment;
    Eigen::Vector3d ad_field;
    for (int i = 0; i < 3; ++i) {
      ad_field[i] = out[i].a * 1e-6;
      for (int k = 0; k < 3; ++k) {
        ad_position(i, k) = -out[i].v[k] * 1e-3;
        ad_moment(i, k) = out[i].v[3 + k] * 1e-3;
      }
    }
    const DipoleFieldJacobian j = dipole_field_jacobian(p.sensor, p.dipole);
    // Both are a few dozen flops of the same well-conditioned expressions: agreement to ~100 eps of the
    // matrix scale.
    EXPECT_LT((j.field - ad_field).norm(), 1e-13 * ad_field.norm()) << n;
    EXPECT_LT((j.d_position - ad_position).norm(), 1e-13 * ad_position.norm()) << n;
    EXPECT_LT((j.d_moment - ad_moment).norm(), 1e-13 * ad_moment.norm()) << n;
  }
}

TEST(DipoleField, JacobianMatchesCentralDifferences) {
  std::mt19937_64 g(99);
  for (int n = 0; n < 200; ++n) {
    const Pose p = random_pose(g);
    const double r = (p.sensor - p.dipole.position).norm();
    const double m = p.dipole.moment.norm();
    const DipoleFieldJacobian j = dipole_field_jacobian(p.sensor, p.dipole);
    // Field scale: |B| <= 2 c m / r^3 with c = 1e-7.
    const double b_scale = 2e-7 * m / (r * r * r);

    // Position: step h = 1e-5 r (near the optimum (eps/(M3/|B|))^(1/3) for this function).
    // Truncation error of the central difference: h^2/6 |d3B/dx3|; each derivative of a homogeneous
    // degree -3 function brings at most a factor (3+k)/r times an angular factor, so
    // |d3B| <= 3*4*5 * 3 * b_scale / r^3 (generous), giving trunc <= h^2/6 * 180 b_scale / r^3.
    // Rounding: two evaluations each with relative error ~ 10 eps, divided by 2h: 10 eps b_scale / h.
    const double h = 1e-5 * r;
    const double trunc = h * h / 6.0 * 180.0 * b_scale / (r * r * r);
    const double round = 10.0 * kEps * b_scale / h;
    // The step is added to coordinates of size |position| and d = sensor - position is rounded at the
    // scale |sensor|: argument errors of eps (|sensor| + |position|), times |dB/dx| <= 3 b_scale / r, / h.
    const double arg_round = kEps * (p.sensor.norm() + p.dipole.position.norm()) * 3.0 * b_scale / r / h;
    const double tol_position = 2.0 * (trunc + round + arg_round);
    for (int k = 0; k < 3; ++k) {
      Dipole plus = p.dipole, minus = p.dipole;
      plus.position[k] += h;
      minus.position[k] -= h;
      const Eigen::Vector3d fd = (dipole_field(p.sensor, plus) - dipole_field(p.sensor, minus)) / (2.0 * h);
      EXPECT_LT((fd - j.d_position.col(k)).cwiseAbs().maxCoeff(), tol_position) << "pose " << n << " axis " << k;
    }
    // Moment: B is linear in m, so the central difference has no truncation error; only rounding:
    // 10 eps b_scale / h_m with h_m = 1e-3 m. Scale of dB/dm: b_scale / m.
    const double hm = 1e-3 * m;
    const double tol_moment = 2.0 * 10.0 * kEps * b_scale / hm;
    for (int k = 0; k < 3; ++k) {
      Dipole plus = p.dipole, minus = p.dipole;
      plus.moment[k] += hm;
      minus.moment[k] -= hm;
      const Eigen::Vector3d fd = (dipole_field(p.sensor, plus) - dipole_field(p.sensor, minus)) / (2.0 * hm);
      EXPECT_LT((fd - j.d_moment.col(k)).cwiseAbs().maxCoeff(), tol_moment) << "pose " << n << " axis " << k;
    }
    // The tolerances are meaningful: both are far below the size of the derivatives themselves.
    EXPECT_LT(tol_position, 1e-6 * 3.0 * b_scale / r);
    EXPECT_LT(tol_moment, 1e-9 * b_scale / m);
  }
}

TEST(DipoleField, JacobianFieldEqualsField) {
  std::mt19937_64 g(3);
  for (int n = 0; n < 50; ++n) {
    const Pose p = random_pose(g);
    const Eigen::Vector3d b = dipole_field(p.sensor, p.dipole);
    EXPECT_LT((dipole_field_jacobian(p.sensor, p.dipole).field - b).norm(), 1e-14 * b.norm());
  }
}

}  // namespace
}  // namespace magtrack
