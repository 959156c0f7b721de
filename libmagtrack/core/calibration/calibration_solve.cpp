// Ceres refinement of the two calibration stages (calibration.hpp). The only translation unit of the
// calibration that includes Ceres. Working units: counts, uT, uT per count.
#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <algorithm>
#include <cstddef>
#include <memory>

#include "calibration_solve.hpp"
#include "magtrack/calibration.hpp"

namespace magtrack::calibration_detail {

namespace {

// A robust loss rho(s) of a reading's squared residual s, applied by rescaling that reading's residual
// by sqrt(rho(s) / s): the sum of squares of the rescaled residuals is exactly sum_n rho(s_n), so the
// solver minimises the robust cost itself, and all readings stay in a few large residual blocks (a
// Ceres loss function would apply to a whole block, i.e. need one block per reading, 6x slower).
template <typename S>
S robust_scale(const S& s, RobustLoss loss, double a) {
  using ceres::log1p;
  using ceres::sqrt;
  using std::log1p;
  using std::sqrt;
  const double a2 = a * a;
  switch (loss) {
    case RobustLoss::kHuber:
      if (s <= a2) return S(1.0);
      return sqrt((2.0 * a * sqrt(s) - a2) / s);
    case RobustLoss::kCauchy:
      if (s < 1e-12 * a2) return S(1.0);
      return sqrt(a2 * log1p(s / a2) / s);
    case RobustLoss::kNone: break;
  }
  return S(1.0);
}

// Readings [begin, begin + count) of one sensor; parameters O (3, counts) and the lower triangle of T
// (6: t00 t10 t11 t20 t21 t22, uT per count).
struct EllipsoidCost {
  const Eigen::Matrix3Xd* v;
  Eigen::Index begin;
  Eigen::Index count;
  double b0;
  bool geometric;
  RobustLoss loss;
  double loss_scale;

  template <typename S>
  bool operator()(const S* o, const S* l, S* r) const {
    for (Eigen::Index n = 0; n < count; ++n) {
      const auto col = v->col(begin + n);
      const S d0 = col(0) - o[0], d1 = col(1) - o[1], d2 = col(2) - o[2];
      const S b0c = l[0] * d0;
      const S b1c = l[1] * d0 + l[2] * d1;
      const S b2c = l[3] * d0 + l[4] * d1 + l[5] * d2;
      const S sq = b0c * b0c + b1c * b1c + b2c * b2c;
      if (geometric) {
        using ceres::sqrt;
        r[n] = b0 - sqrt(sq);
      } else {
        r[n] = (b0 * b0 - sq) / (2.0 * b0);
      }
      if (loss != RobustLoss::kNone) r[n] *= robust_scale(S(r[n] * r[n]), loss, loss_scale);
    }
    return true;
  }
};

// Residual b_ref - R b_k; parameter: quaternion (w, x, y, z), Ceres order.
struct RotationCost {
  const Eigen::Matrix3Xd* ref;
  const Eigen::Matrix3Xd* k;
  Eigen::Index begin;
  Eigen::Index count;
  RobustLoss loss;
  double loss_scale;

  template <typename S>
  bool operator()(const S* q, S* r) const {
    for (Eigen::Index n = 0; n < count; ++n) {
      const S p[3] = {S((*k)(0, begin + n)), S((*k)(1, begin + n)), S((*k)(2, begin + n))};
      S out[3];
      ceres::QuaternionRotatePoint(q, p, out);
      for (Eigen::Index i = 0; i < 3; ++i) r[3 * n + i] = (*ref)(i, begin + n) - out[i];
      if (loss != RobustLoss::kNone) {
        const S f = robust_scale(S(r[3 * n] * r[3 * n] + r[3 * n + 1] * r[3 * n + 1] + r[3 * n + 2] * r[3 * n + 2]),
                                 loss, loss_scale);
        for (Eigen::Index i = 0; i < 3; ++i) r[3 * n + i] *= f;
      }
    }
    return true;
  }
};

ceres::Solver::Options solver_options(int max_iterations) {
  ceres::Solver::Options o;
  o.minimizer_type = ceres::TRUST_REGION;
  o.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  o.linear_solver_type = ceres::DENSE_QR;
  o.max_num_iterations = max_iterations;
  o.function_tolerance = 1e-10;
  o.gradient_tolerance = 1e-14;
  o.parameter_tolerance = 1e-10;
  o.num_threads = 1;
  o.logging_type = ceres::SILENT;
  o.minimizer_progress_to_stdout = false;
  return o;
}

// Readings per residual block.
constexpr Eigen::Index kBlock = 512;

}  // namespace

RefineResult refine_ellipsoid(const Eigen::Matrix3Xd& v, double b0, CalibrationResidual residual, RobustLoss loss,
                              double loss_scale, int max_iterations, Eigen::Vector3d& offset, Eigen::Matrix3d& t) {
  double o[3] = {offset(0), offset(1), offset(2)};
  double l[6] = {t(0, 0), t(1, 0), t(1, 1), t(2, 0), t(2, 1), t(2, 2)};
  ceres::Problem::Options po;
  ceres::Problem problem(po);
  const Eigen::Index n = v.cols();
  const Eigen::Index block = kBlock;
  for (Eigen::Index b = 0; b < n; b += block) {
    const Eigen::Index c = std::min(block, n - b);
    auto* cost = new ceres::AutoDiffCostFunction<EllipsoidCost, ceres::DYNAMIC, 3, 6>(
        new EllipsoidCost{&v, b, c, b0, residual == CalibrationResidual::kGeometric, loss, loss_scale},
        static_cast<int>(c));
    problem.AddResidualBlock(cost, nullptr, o, l);
  }
  ceres::Solver::Summary summary;
  ceres::Solve(solver_options(max_iterations), &problem, &summary);
  RefineResult result;
  result.iterations = static_cast<int>(summary.iterations.size());
  result.converged = summary.termination_type == ceres::CONVERGENCE;
  offset = Eigen::Vector3d(o[0], o[1], o[2]);
  t.setZero();
  t(0, 0) = l[0];
  t(1, 0) = l[1];
  t(1, 1) = l[2];
  t(2, 0) = l[3];
  t(2, 1) = l[4];
  t(2, 2) = l[5];
  return result;
}

RefineResult refine_rotation(const Eigen::Matrix3Xd& b_ref, const Eigen::Matrix3Xd& b_k, RobustLoss loss,
                             double loss_scale, int max_iterations, Eigen::Matrix3d& r) {
  const Eigen::Quaterniond q0(r);
  double q[4] = {q0.w(), q0.x(), q0.y(), q0.z()};
  ceres::Problem problem;
  const Eigen::Index n = b_k.cols();
  const Eigen::Index block = kBlock;
  for (Eigen::Index b = 0; b < n; b += block) {
    const Eigen::Index c = std::min(block, n - b);
    auto* cost = new ceres::AutoDiffCostFunction<RotationCost, ceres::DYNAMIC, 4>(
        new RotationCost{&b_ref, &b_k, b, c, loss, loss_scale}, static_cast<int>(3 * c));
    problem.AddResidualBlock(cost, nullptr, q);
  }
  problem.SetManifold(q, new ceres::QuaternionManifold);
  ceres::Solver::Summary summary;
  ceres::Solve(solver_options(max_iterations), &problem, &summary);
  RefineResult result;
  result.iterations = static_cast<int>(summary.iterations.size());
  result.converged = summary.termination_type == ceres::CONVERGENCE;
  r = Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized().toRotationMatrix();
  return result;
}

}  // namespace magtrack::calibration_detail
