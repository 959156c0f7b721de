// The precision of a calibration: standard errors from the normal equations of both stages, and the
// coverage advice (calibration_precision.hpp gives the model and its limits).
#include "calibration_precision.hpp"

#include <fmt/format.h>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/SVD>

#include <array>
#include <cmath>
#include <numbers>

namespace magtrack::calibration_detail {

namespace {

constexpr double kRadToDeg = 180.0 / std::numbers::pi;

Vector9d pack(const Eigen::Vector3d& o, const Eigen::Matrix3d& t) {
  Vector9d p;
  p << o, t(0, 0), t(1, 0), t(1, 1), t(2, 0), t(2, 1), t(2, 2);
  return p;
}

void unpack(const Vector9d& p, Eigen::Vector3d& o, Eigen::Matrix3d& t) {
  o = p.head<3>();
  t << p(3), 0.0, 0.0, p(4), p(5), 0.0, p(6), p(7), p(8);
}

// Central-difference steps: 1e-3 count for the offsets, 1e-7 of the scale for T's entries.
Vector9d steps(const Eigen::Matrix3d& t) {
  Vector9d h;
  const double scale = t.diagonal().cwiseAbs().maxCoeff();
  h << 1e-3, 1e-3, 1e-3, Eigen::Matrix<double, 6, 1>::Constant(1e-7 * scale);
  return h;
}

// offset_ut (3), gain (3), non-orthogonality deg (3) of a parameter vector.
Vector9d derived(const Vector9d& p, double lsb_per_ut) {
  Eigen::Vector3d o;
  Eigen::Matrix3d t;
  unpack(p, o, t);
  const Eigen::Matrix3d inv = t.inverse();
  const Eigen::Matrix3d dirs = inv.rowwise().normalized();
  Vector9d d;
  d.head<3>() = t * o;
  for (Eigen::Index i = 0; i < 3; ++i) d(3 + i) = inv.row(i).norm() / lsb_per_ut;
  d.tail<3>() = Eigen::Vector3d(std::asin(dirs(1, 0)), std::asin(dirs(2, 0)), std::asin(dirs(2, 1))) * kRadToDeg;
  return d;
}

Eigen::Vector3d sqrt_diagonal(const Eigen::Matrix3d& c) {
  return c.diagonal().cwiseMax(0.0).cwiseSqrt();
}

// The least-squares rotation of the shared readings as a function of both sensors' Stage-1 parameters,
// from the sums sum v0 vk^T, sum v0, sum vk (H is bilinear in the offsets).
struct AlignmentSums {
  Eigen::Matrix3d s = Eigen::Matrix3d::Zero();
  Eigen::Vector3d s0 = Eigen::Vector3d::Zero(), sk = Eigen::Vector3d::Zero();
  double m = 0.0;

  Eigen::Matrix3d rotation(const Vector9d& p0, const Vector9d& pk) const {
    Eigen::Vector3d o0, ok;
    Eigen::Matrix3d t0, tk;
    unpack(p0, o0, t0);
    unpack(pk, ok, tk);
    const Eigen::Matrix3d h = t0 * (s - o0 * sk.transpose() - s0 * ok.transpose() + m * o0 * ok.transpose()) *
                              tk.transpose();
    const Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
    const Eigen::Vector3d d(1.0, 1.0, (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0);
    return svd.matrixU() * d.asDiagonal() * svd.matrixV().transpose();
  }
};

Eigen::Vector3d rotation_vector(const Eigen::Matrix3d& r) {
  const Eigen::AngleAxisd aa(r);
  return aa.angle() * aa.axis();
}

}  // namespace

double robust_weight(double r2, RobustLoss loss, double a) {
  switch (loss) {
    case RobustLoss::kHuber: return r2 <= a * a ? 1.0 : a / std::sqrt(r2);
    case RobustLoss::kCauchy: return 1.0 / (1.0 + r2 / (a * a));
    case RobustLoss::kNone: break;
  }
  return 1.0;
}

bool ellipsoid_covariance(const Eigen::Matrix3Xd& v, const Eigen::Vector3d& o, const Eigen::Matrix3d& t, double b0,
                          RobustLoss loss, double loss_scale, Matrix9d& cov) {
  Matrix9d jtj = Matrix9d::Zero();
  double sum_r2 = 0.0, sum_w = 0.0;
  for (Eigen::Index n = 0; n < v.cols(); ++n) {
    const Eigen::Vector3d d = v.col(n) - o;
    const Eigen::Vector3d b = t * d;
    const double nb = b.norm();
    if (!(nb > 0.0)) continue;
    const double r2 = (b0 - nb) * (b0 - nb);
    const double w = robust_weight(r2, loss, loss_scale);
    sum_r2 += w * r2;
    sum_w += w;
    jtj.selfadjointView<Eigen::Lower>().rankUpdate(ellipsoid_jacobian_row(d, b, nb, t), w);
  }
  if (!(sum_w > 9.0)) return false;
  jtj = jtj.selfadjointView<Eigen::Lower>();
  // Column scaling keeps the inverse accurate (offsets in counts, T in uT per count).
  const Vector9d dg = jtj.diagonal();
  if (!(dg.minCoeff() > 0.0)) return false;
  const Vector9d sc = dg.cwiseSqrt().cwiseInverse();
  const Matrix9d scaled = sc.asDiagonal() * jtj * sc.asDiagonal();
  const Eigen::LDLT<Matrix9d> ldlt(scaled);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-14 * ldlt.vectorD().maxCoeff())) return false;
  const double s2 = sum_r2 / (sum_w - 9.0);
  cov = s2 * sc.asDiagonal() * ldlt.solve(Matrix9d::Identity()) * sc.asDiagonal();
  return cov.allFinite();
}

DerivedSigmas derived_sigmas(const Eigen::Vector3d& o, const Eigen::Matrix3d& t, double lsb_per_ut, const Matrix9d& cov) {
  const Vector9d p = pack(o, t);
  const Vector9d h = steps(t);
  Matrix9d d;
  for (Eigen::Index i = 0; i < 9; ++i) {
    Vector9d hi = Vector9d::Zero();
    hi(i) = h(i);
    d.col(i) = (derived(p + hi, lsb_per_ut) - derived(p - hi, lsb_per_ut)) / (2.0 * h(i));
  }
  const Matrix9d c = d * cov * d.transpose();
  const Vector9d s = c.diagonal().cwiseMax(0.0).cwiseSqrt();
  return {s.head<3>(), s.segment<3>(3), s.tail<3>()};
}

Eigen::Vector3d rotation_sigmas_deg(const Eigen::Matrix3Xd& v0, const Eigen::Matrix3Xd& vk, const Eigen::Vector3d& o0,
                                    const Eigen::Matrix3d& t0, const Matrix9d& cov0, const Eigen::Vector3d& ok,
                                    const Eigen::Matrix3d& tk, const Matrix9d& covk, const Eigen::Matrix3d& r,
                                    RobustLoss loss, double loss_scale) {
  // Noise: the normal equations of the rotation vector, scaled by the alignment residual.
  AlignmentSums sums;
  Eigen::Matrix3d normal = Eigen::Matrix3d::Zero();
  double sum_r2 = 0.0, sum_w = 0.0;
  for (Eigen::Index n = 0; n < v0.cols(); ++n) {
    const Eigen::Vector3d b0 = t0 * (v0.col(n) - o0);
    const Eigen::Vector3d bk = tk * (vk.col(n) - ok);
    const double r2 = (b0 - r * bk).squaredNorm();
    const double w = robust_weight(r2, loss, loss_scale);
    normal += w * (bk.squaredNorm() * Eigen::Matrix3d::Identity() - bk * bk.transpose());
    sum_r2 += w * r2;
    sum_w += w;
    sums.s += v0.col(n) * vk.col(n).transpose();
    sums.s0 += v0.col(n);
    sums.sk += vk.col(n);
  }
  sums.m = static_cast<double>(v0.cols());
  const Eigen::Vector3d nan = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  if (v0.cols() < 3) return nan;
  const Eigen::FullPivLU<Eigen::Matrix3d> lu(normal);
  if (!lu.isInvertible()) return nan;
  Eigen::Matrix3d cov = sum_r2 / (3.0 * sum_w - 3.0) * lu.inverse();

  // Stage 1 of both sensors carried through the least-squares rotation.
  const Vector9d p0 = pack(o0, t0), pk = pack(ok, tk);
  const Vector9d h0 = steps(t0), hk = steps(tk);
  Eigen::Matrix<double, 3, 9> g0, gk;
  for (Eigen::Index i = 0; i < 9; ++i) {
    Vector9d e0 = Vector9d::Zero(), ek = Vector9d::Zero();
    e0(i) = h0(i);
    ek(i) = hk(i);
    g0.col(i) = (rotation_vector(r.transpose() * sums.rotation(p0 + e0, pk)) -
                 rotation_vector(r.transpose() * sums.rotation(p0 - e0, pk))) / (2.0 * h0(i));
    gk.col(i) = (rotation_vector(r.transpose() * sums.rotation(p0, pk + ek)) -
                 rotation_vector(r.transpose() * sums.rotation(p0, pk - ek))) / (2.0 * hk(i));
  }
  cov += g0 * cov0 * g0.transpose() + gk * covk * gk.transpose();
  return sqrt_diagonal(cov) * kRadToDeg;
}

std::vector<std::string> missing_attitudes(const Eigen::Matrix3Xd& u, const std::string& frame) {
  // Share of an even tumble's readings within 45 deg of a direction: the cap's area, (1 - cos 45) / 2.
  constexpr double kCapCos = 0.70710678118654752;
  constexpr double kEvenShare = (1.0 - kCapCos) / 2.0;
  static constexpr std::array<const char*, 3> kAxis{"x", "y", "z"};
  std::vector<std::string> out;
  const auto n = static_cast<double>(u.cols());
  if (u.cols() == 0) return out;
  for (int axis = 0; axis < 3; ++axis) {
    for (const int sign : {+1, -1}) {
      std::size_t hits = 0;
      for (Eigen::Index c = 0; c < u.cols(); ++c) hits += sign * u(axis, c) >= kCapCos ? 1u : 0u;
      const double share = static_cast<double>(hits) / n;
      if (share >= 0.25 * kEvenShare) continue;
      // The field along +axis: in a downward field (the earth's north of the equator) that axis points down.
      const bool down = sign > 0;
      std::string action;
      if (axis == 2)
        action = down ? "turn it upside down and rotate it about the vertical"
                      : "lay it face up and rotate it about the vertical";
      else
        action = fmt::format("stand it on an edge with its {} axis pointing {} and rotate it about the vertical",
                             kAxis[static_cast<std::size_t>(axis)], down ? "down" : "up");
      const std::string how_many =
          hits == 0 ? std::string("no readings")
                    : fmt::format("few readings ({:.1f} % of them, where an even tumble gives {:.0f} %)", 100 * share,
                                  100 * kEvenShare);
      out.push_back(fmt::format("{} with {} {} axis pointing {}: {}", how_many, frame, kAxis[static_cast<std::size_t>(axis)], down ? "down" : "up", action));
    }
  }
  return out;
}

}  // namespace magtrack::calibration_detail
