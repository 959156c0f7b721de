// Magnet models: see magnet_model.hpp for the formulas and their sources.
#include "magtrack/magnet_model.hpp"

#include <Eigen/Geometry>
#include <fmt/format.h>

#include <array>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <numbers>
#include <string>

namespace magtrack {
namespace {

constexpr double kPi = std::numbers::pi;

// Y(k) = int_0^{pi/2} sin^2 t (2 - 3 sin^2 t) / sqrt(1 - k^2 sin^2 t) dt as a series in k^2: near the
// axis cel(kc, 1, 1, -1) = k^2 Y(k) (integrate d/dt(sin t cos t sqrt(1 - k^2 sin^2 t)) = 0), which gives
// B_rho / rho without the cancellation of the closed form. Terms: c_n k^2n (2 W_{n+1} - 3 W_{n+2}),
// c_n = binom(2n, n) / 4^n, W_j = int sin^2j = (pi/2) (2j-1)!! / (2j)!!.
constexpr int kSeriesTerms = 10;
std::array<double, kSeriesTerms> series_coefficients() {
  std::array<double, kSeriesTerms + 3> w{};
  w[0] = kPi / 2;
  for (int j = 1; j < kSeriesTerms + 3; ++j) w[static_cast<std::size_t>(j)] = w[static_cast<std::size_t>(j - 1)] * (2.0 * j - 1.0) / (2.0 * j);
  std::array<double, kSeriesTerms> out{};
  double cn = 1.0;
  for (int n = 0; n < kSeriesTerms; ++n) {
    const auto un = static_cast<std::size_t>(n);
    out[un] = cn * (2.0 * w[un + 1] - 3.0 * w[un + 2]);
    cn *= (2.0 * n + 1.0) / (2.0 * n + 2.0);
  }
  return out;
}
const std::array<double, kSeriesTerms> kSeries = series_coefficients();
// Below this k^2 the series (error < k^20 ~ 1e-20) replaces cel(kc, 1, 1, -1) / k^2.
constexpr double kSeriesLimit = 0.01;

double y_series(double k2) {
  double v = 0.0;
  for (int n = kSeriesTerms - 1; n >= 0; --n) v = v * k2 + kSeries[static_cast<std::size_t>(n)];
  return v;
}

// One end (z = zz relative to that end's plane) of the cylinder: the D&O terms and the end loop.
struct EndTerms {
  double brho = 0.0;       // alpha cel(k, 1, 1, -1)
  double brho_over = 0.0;  // the same / rho (finite on the axis)
  double bz = 0.0;         // beta cel(k, g^2, 1, g)
  double loop_z = 0.0;     // the end loop's B_z per (mu0 I / pi)
  double loop_rho = 0.0;   // its B_rho per (mu0 I / pi)
};

EndTerms end_terms(double rho, double zz, double a) {
  EndTerms t;
  const double sp2 = zz * zz + (rho + a) * (rho + a);  // beta_loop^2
  const double sm2 = zz * zz + (a - rho) * (a - rho);  // alpha_loop^2
  const double sp = std::sqrt(sp2);
  const double alpha = a / sp;
  const double beta = zz / sp;
  const double kc = std::sqrt(sm2 / sp2);
  const double k2 = 4.0 * a * rho / sp2;
  const double g = (a - rho) / (a + rho);
  t.bz = beta * bulirsch_cel(kc, g * g, 1.0, g);
  if (k2 < kSeriesLimit) {
    const double y = y_series(k2);
    t.brho = alpha * k2 * y;
    t.brho_over = alpha * (4.0 * alpha * alpha / a) * y;  // k^2 / rho = 4 alpha^2 / a
  } else {
    t.brho = alpha * bulirsch_cel(kc, 1.0, 1.0, -1.0);
    t.brho_over = t.brho / rho;
  }
  // Loop of radius a in the plane of this end: B_z = [(a^2 - rho^2 - z^2) E + alpha_l^2 K] / (2 alpha_l^2 beta_l),
  // B_rho = z a cel(kc, 1, 1, -kc^2) / (alpha_l^2 beta_l) (times mu0 I / pi).
  const double kk = bulirsch_cel(kc, 1.0, 1.0, 1.0);
  const double ee = bulirsch_cel(kc, 1.0, 1.0, kc * kc);
  t.loop_z = ((a * a - rho * rho - zz * zz) * ee + sm2 * kk) / (2.0 * sm2 * sp);
  t.loop_rho = zz * a * bulirsch_cel(kc, 1.0, 1.0, -kc * kc) / (sm2 * sp);
  return t;
}

Eigen::Matrix3d cross_matrix(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return m;
}

bool parse_mm(std::string_view text, double* out) {
  const std::string s(text);
  if (s.empty()) return false;
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(s.c_str(), &end);
  if (end != s.c_str() + s.size() || errno != 0 || !std::isfinite(v) || !(v > 0.0)) return false;
  *out = v * 1e-3;
  return true;
}

}  // namespace

double bulirsch_cel(double kc, double p, double c, double s) {
  if (kc == 0.0 || !std::isfinite(kc) || !std::isfinite(p)) return std::numeric_limits<double>::quiet_NaN();
  // The iteration converges quadratically: stopping at a relative step of 1e-8 leaves ~1e-16.
  constexpr double kTolerance = 1e-8;
  double k = std::abs(kc);
  double pp = p, cc = c, ss = s, em = 1.0;
  if (p > 0.0) {
    pp = std::sqrt(p);
    ss = s / pp;
  } else {
    double f = kc * kc;
    double q = 1.0 - f;
    const double g = 1.0 - pp;
    f -= pp;
    q *= ss - c * pp;
    pp = std::sqrt(f / g);
    cc = (c - ss) / g;
    ss = -q / (g * g * pp) + cc * pp;
  }
  double f = cc;
  cc += ss / pp;
  double g = k / pp;
  ss = 2.0 * (ss + f * g);
  pp += g;
  g = em;
  em += k;
  double kk = k;
  for (int i = 0; i < 60 && std::abs(g - k) > g * kTolerance; ++i) {
    k = 2.0 * std::sqrt(kk);
    kk = k * em;
    f = cc;
    cc += ss / pp;
    g = kk / pp;
    ss = 2.0 * (ss + f * g);
    pp += g;
    g = em;
    em += k;
  }
  return 0.5 * kPi * (ss + cc * em) / (em * (em + pp));
}

void cylinder_field_jacobian(const Eigen::Vector3d& d, const Eigen::Vector3d& m, double a, double b, double c,
                             Eigen::Vector3d* field, Eigen::Matrix3d* dB_dd, Eigen::Matrix3d* dB_dm) {
  const double mn = m.norm();
  if (!(mn > 0.0)) {
    field->setZero();
    if (dB_dd != nullptr) dB_dd->setZero();
    if (dB_dm != nullptr) {
      // At m = 0 the field is linear in m with the dipole's leading term; the direction is undefined.
      const double r2 = d.squaredNorm();
      const double ir3 = 1.0 / (r2 * std::sqrt(r2));
      *dB_dm = c * (3.0 * ir3 / r2 * (d * d.transpose()) - ir3 * Eigen::Matrix3d::Identity());
    }
    return;
  }
  const Eigen::Vector3d u = m / mn;
  const double z = d.dot(u);
  const Eigen::Vector3d perp = d - z * u;
  const double rho = perp.norm();
  Eigen::Vector3d e = rho > 0.0 ? Eigen::Vector3d(perp / rho) : u.unitOrthogonal();
  // B_0 = mu0 M / pi = 4 c |m| / V.
  const double b0 = 4.0 * c * mn / (2.0 * kPi * a * a * b);
  const EndTerms tp = end_terms(rho, z + b, a);
  const EndTerms tm = end_terms(rho, z - b, a);
  const double brho = b0 * (tp.brho - tm.brho);
  const double bz = b0 * a / (a + rho) * (tp.bz - tm.bz);
  *field = brho * e + bz * u;
  if (dB_dd == nullptr && dB_dm == nullptr) return;
  const double q = b0 * (tp.brho_over - tm.brho_over);  // B_rho / rho
  const double gzz = b0 * (tp.loop_z - tm.loop_z);      // dB_z / dz
  const double gzr = b0 * (tp.loop_rho - tm.loop_rho);  // dB_z / drho = dB_rho / dz
  // G = Gzz u u^T + Gzr (e u^T + u e^T) + q (I - u u^T) - (2 q + Gzz) e e^T (symmetric, traceless).
  Eigen::Matrix3d grad = (gzz - q) * (u * u.transpose()) + gzr * (e * u.transpose() + u * e.transpose()) -
                         (2.0 * q + gzz) * (e * e.transpose());
  grad.diagonal().array() += q;
  if (dB_dd != nullptr) *dB_dd = grad;
  if (dB_dm != nullptr)
    *dB_dm = (*field * u.transpose() + (grad * cross_matrix(d) - cross_matrix(*field)) * cross_matrix(u)) / mn;
}

bool MagnetModel::contains(const Eigen::Vector3d& p, const Eigen::Vector3d& axis) const {
  switch (shape) {
    case Shape::kPointDipole: return false;
    case Shape::kSphere: return p.norm() < 0.5 * diameter;
    case Shape::kCylinder: {
      const double z = p.dot(axis);
      return std::abs(z) < 0.5 * height && (p - z * axis).norm() < 0.5 * diameter;
    }
  }
  return false;
}

bool MagnetModel::IsValid(std::string* error) const {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  switch (shape) {
    case Shape::kPointDipole: return true;
    case Shape::kSphere:
      if (!(diameter >= 0.0 && std::isfinite(diameter))) return fail("sphere: the diameter must be >= 0 (m)");
      return true;
    case Shape::kCylinder:
      if (!(diameter > 0.0 && std::isfinite(diameter)) || !(height > 0.0 && std::isfinite(height)))
        return fail("cylinder: the diameter and height must be positive (m)");
      return true;
  }
  return fail("magnet model: unknown shape");
}

std::string MagnetModel::describe() const {
  switch (shape) {
    case Shape::kPointDipole: return "dipole";
    case Shape::kSphere: return diameter > 0 ? fmt::format("sphere:{:g}", diameter * 1e3) : std::string("sphere");
    case Shape::kCylinder: return fmt::format("cylinder:{:g},{:g}", diameter * 1e3, height * 1e3);
  }
  return "unknown";
}

bool parse_magnet_model(std::string_view text, MagnetModel* out, std::string* error) {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  const std::string_view syntax = "give dipole, sphere, sphere:D_mm or cylinder:D_mm,H_mm";
  if (text == "dipole" || text == "point") {
    *out = MagnetModel::point_dipole();
    return true;
  }
  if (text == "sphere") {
    *out = MagnetModel::sphere();
    return true;
  }
  if (text.starts_with("sphere:")) {
    double d = 0.0;
    if (!parse_mm(text.substr(7), &d)) return fail(fmt::format("'{}': the diameter must be a positive number of mm; {}", text, syntax));
    *out = MagnetModel::sphere(d);
    return true;
  }
  if (text.starts_with("cylinder:")) {
    const std::string_view rest = text.substr(9);
    const std::size_t comma = rest.find(',');
    double d = 0.0, h = 0.0;
    if (comma == std::string_view::npos || !parse_mm(rest.substr(0, comma), &d) || !parse_mm(rest.substr(comma + 1), &h))
      return fail(fmt::format("'{}': need two positive numbers of mm, diameter and height; {}", text, syntax));
    *out = MagnetModel::cylinder(d, h);
    return true;
  }
  return fail(fmt::format("'{}': unknown magnet model; {}", text, syntax));
}

Eigen::Vector3d magnet_field(const Eigen::Vector3d& point, const Dipole& magnet, const MagnetModel& model) {
  if (!model.finite()) return dipole_field(point, magnet);
  Eigen::Vector3d b;
  cylinder_field_jacobian(point - magnet.position, magnet.moment, 0.5 * model.diameter, 0.5 * model.height, kMu0Over4Pi,
                          &b, nullptr, nullptr);
  return b;
}

}  // namespace magtrack
