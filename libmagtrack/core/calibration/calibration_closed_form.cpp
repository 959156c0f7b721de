// The calibration's closed forms: the algebraic ellipsoid fit (stage 1's start), the Kabsch rotation
// (stage 2's start), Euler angles, and the quality figures (sphere coverage, condition number).
#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "calibration/calibration_internal.hpp"
#include "calibration/calibration_precision.hpp"

namespace magtrack::calibration_detail {

namespace {

// Lower-triangular T with T^T T = M (M symmetric positive definite), positive diagonal.
bool lower_factor(const Eigen::Matrix3d& m, Eigen::Matrix3d& t) {
  Eigen::Matrix3d p = Eigen::Matrix3d::Zero();
  p(0, 2) = p(1, 1) = p(2, 0) = 1.0;
  const Eigen::LLT<Eigen::Matrix3d> llt(p * m * p);
  if (llt.info() != Eigen::Success) return false;
  const Eigen::Matrix3d l = llt.matrixL();
  t = p * l.transpose() * p;
  return true;
}

}  // namespace

// 10 coefficients, unit norm, fitted to centred, scaled readings.
EllipsoidStart algebraic_ellipsoid(const Eigen::Matrix3Xd& v) {
  EllipsoidStart out;
  const Eigen::Vector3d mean = v.rowwise().mean();
  const double scale = std::sqrt((v.colwise() - mean).squaredNorm() / static_cast<double>(v.cols()));
  if (!(scale > 0.5)) {  // less than half a count of spread
    out.why = "all its readings are (nearly) identical: the sensor does not respond, or the array was not turned";
    return out;
  }
  Eigen::Matrix<double, 10, 10> s = Eigen::Matrix<double, 10, 10>::Zero();
  for (Eigen::Index n = 0; n < v.cols(); ++n) {
    const Eigen::Vector3d x = (v.col(n) - mean) / scale;
    Eigen::Matrix<double, 10, 1> d;
    d << x(0) * x(0), x(1) * x(1), x(2) * x(2), 2 * x(0) * x(1), 2 * x(0) * x(2), 2 * x(1) * x(2), 2 * x(0),
        2 * x(1), 2 * x(2), 1.0;
    s.selfadjointView<Eigen::Lower>().rankUpdate(d);
  }
  s = s.selfadjointView<Eigen::Lower>();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 10, 10>> es(s);
  if (es.info() != Eigen::Success) {
    out.why = "the ellipsoid fit failed numerically";
    return out;
  }
  // A second (near-)zero eigenvalue: the readings lie on a family of quadrics (a plane or a curve).
  if (es.eigenvalues()(1) < 1e-9 * es.eigenvalues()(9)) {
    out.why = "its readings do not determine an ellipsoid (they lie on a plane or a curve: stuck axis, or too "
              "little rotation)";
    return out;
  }
  const Eigen::Matrix<double, 10, 1> p = es.eigenvectors().col(0);
  Eigen::Matrix3d a;
  a << p(0), p(3), p(4), p(3), p(1), p(5), p(4), p(5), p(2);
  const Eigen::Vector3d g(p(6), p(7), p(8));
  const Eigen::FullPivLU<Eigen::Matrix3d> lu(a);
  if (!lu.isInvertible()) {
    out.why = "its readings fit a degenerate quadric, not an ellipsoid (stuck axis or too little rotation)";
    return out;
  }
  const Eigen::Vector3d centre = -lu.solve(g);
  const double k = centre.dot(a * centre) - p(9);
  const Eigen::Matrix3d m = a / k;
  Eigen::Matrix3d t;
  if (!std::isfinite(k) || k == 0.0 || !lower_factor(m, t)) {
    out.why = "its readings fit a hyperboloid, not an ellipsoid (stuck axis or too little rotation)";
    return out;
  }
  out.offset = mean + scale * centre;
  out.unit_t = t / scale;
  out.ok = true;
  return out;
}

std::size_t sphere_cell(const Eigen::Vector3d& u, int bands) {
  const auto nb = static_cast<std::size_t>(bands);
  const double fz = (u(2) + 1.0) * 0.5 * static_cast<double>(bands);
  const double fp = (std::atan2(u(1), u(0)) + std::numbers::pi) / (2 * std::numbers::pi) * 2.0 * static_cast<double>(bands);
  const auto iz = std::min(nb - 1, static_cast<std::size_t>(std::max(0.0, fz)));
  const auto ip = std::min(2 * nb - 1, static_cast<std::size_t>(std::max(0.0, fp)));
  return iz * 2 * nb + ip;
}

double sphere_coverage(const Eigen::Matrix3Xd& b, int bands) {
  const auto nb = static_cast<std::size_t>(bands);
  std::vector<std::uint8_t> hit(2 * nb * nb, 0);
  for (Eigen::Index n = 0; n < b.cols(); ++n) {
    const double norm = b.col(n).norm();
    if (!(norm > 0.0)) continue;
    hit[sphere_cell(b.col(n) / norm, bands)] = 1;
  }
  std::size_t visited = 0;
  for (const auto h : hit) visited += h;
  return static_cast<double>(visited) / static_cast<double>(hit.size());
}

double fit_condition(const Eigen::Matrix3Xd& v, const Eigen::Vector3d& o, const Eigen::Matrix3d& t) {
  Eigen::Matrix<double, 9, 9> jtj = Eigen::Matrix<double, 9, 9>::Zero();
  for (Eigen::Index n = 0; n < v.cols(); ++n) {
    const Eigen::Vector3d d = v.col(n) - o;
    const Eigen::Vector3d b = t * d;
    const double nb = b.norm();
    if (!(nb > 0.0)) continue;
    jtj.selfadjointView<Eigen::Lower>().rankUpdate(calibration_detail::ellipsoid_jacobian_row(d, b, nb, t));
  }
  jtj = jtj.selfadjointView<Eigen::Lower>();
  const Eigen::Matrix<double, 9, 1> dg = jtj.diagonal();
  for (int i = 0; i < 9; ++i) {
    if (!(dg(i) > 0.0)) return std::numeric_limits<double>::infinity();
  }
  const Eigen::Matrix<double, 9, 1> s = dg.cwiseSqrt().cwiseInverse();
  const Eigen::Matrix<double, 9, 9> scaled = s.asDiagonal() * jtj * s.asDiagonal();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 9, 9>> es(scaled, Eigen::EigenvaluesOnly);
  const double lo = es.eigenvalues()(0), hi = es.eigenvalues()(8);
  if (!(lo > 0.0)) return std::numeric_limits<double>::infinity();
  return std::sqrt(hi / lo);
}

Eigen::Matrix3d kabsch(const Eigen::Matrix3d& h) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Vector3d d(1.0, 1.0, (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0);
  return svd.matrixU() * d.asDiagonal() * svd.matrixV().transpose();
}

Eigen::Vector3d euler_zyx_deg(const Eigen::Matrix3d& r) {
  const double theta = std::asin(std::clamp(-r(2, 0), -1.0, 1.0));
  const double phi = std::atan2(r(2, 1), r(2, 2));
  const double psi = std::atan2(r(1, 0), r(0, 0));
  return Eigen::Vector3d(phi, theta, psi) * kRadToDeg;
}

}  // namespace magtrack::calibration_detail
