// Internals of DipoleFit shared by its solver translation units: the scaled problem (residual kernel
// and normal equations), the small fixed-size Cholesky, and the solver interface. Not installed.
#pragma once

// Eigen sends any product with rows + cols + depth >= 20 to its blocked GEMM, whose packing overhead
// is most of the run time for the 9x10 and 9x3 products of a small fit (measured: 3x slower). Raise the
// threshold for the fit's translation units, whose matrices are all at most 28 wide. Must precede Eigen:
// Eigen reads it once, when its first header is included, so a translation unit that includes Eigen (or
// Ceres) before this header would keep the default silently; that is an error here.
#if defined(EIGEN_CORE_H) && EIGEN_GEMM_TO_COEFFBASED_THRESHOLD < 64
#error "dipole_fit_internal.hpp must be included before any Eigen or Ceres header (it configures Eigen)"
#endif
#ifndef EIGEN_GEMM_TO_COEFFBASED_THRESHOLD
#define EIGEN_GEMM_TO_COEFFBASED_THRESHOLD 64
#endif
#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <memory>

#include "magtrack/dipole_fit.hpp"

namespace magtrack::fit_detail {

// Internal scaled units: mm, mA m^2, uT (the dipole constant becomes kScaledFieldConstant = 1e5).
constexpr double kLengthScale = 1e3;  // m -> mm
constexpr double kMomentScale = 1e3;  // A m^2 -> mA m^2
constexpr double kFieldScale = 1e6;   // T -> uT

using Mat32 = Eigen::Matrix<double, 3, 2>;

// An orthonormal basis (u0, e1, e2) around a direction, for the 2-parameter tangent-plane chart.
inline Eigen::Matrix3d tangent_basis(const Eigen::Vector3d& direction) {
  Eigen::Vector3d u = direction;
  const double n = u.norm();
  u = (n > 0 && std::isfinite(n)) ? Eigen::Vector3d(u / n) : Eigen::Vector3d::UnitZ();
  Eigen::Index axis = 0;
  u.cwiseAbs().minCoeff(&axis);
  const Eigen::Vector3d e1 = u.cross(Eigen::Vector3d::Unit(axis)).normalized();
  Eigen::Matrix3d b;
  b.col(0) = u;
  b.col(1) = e1;
  b.col(2) = u.cross(e1);
  return b;
}

// Point on the sphere of radius `radius` for chart coordinates (a, b), and its 3x2 derivative.
inline void chart_point(const Eigen::Matrix3d& basis, double radius, const double* ab, Eigen::Vector3d* v, Mat32* dv) {
  const Eigen::Vector3d w = basis.col(0) + ab[0] * basis.col(1) + ab[1] * basis.col(2);
  const double n = w.norm();
  const Eigen::Vector3d u = w / n;
  *v = radius * u;
  if (dv != nullptr) {
    const Eigen::Matrix3d p = (Eigen::Matrix3d::Identity() - u * u.transpose()) * (radius / n);
    dv->col(0) = p * basis.col(1);
    dv->col(1) = p * basis.col(2);
  }
}


struct Problem {
  int num_dipoles = 1;
  bool moment_on_sphere = false;
  BackgroundModel background_model = BackgroundModel::kFree;
  int dipole_stride = 6;
  int background_offset = 6;
  int num_parameters = 9;
  int sensors = 0;

  Eigen::Matrix3Xd sensor_mm;   // sensor positions, mm
  Eigen::Matrix3Xd measured;    // uT, this frame
  Eigen::VectorXd base_weight;  // sqrt(weight)/sigma_uT per sensor, 0 when excluded
  Eigen::VectorXd weight;       // base_weight, zeroed for sensors invalid in this frame

  std::array<Eigen::Matrix3d, kMaxDipoles> moment_basis;
  Eigen::Matrix3d background_basis = Eigen::Matrix3d::Identity();
  double moment_radius = 0.0;       // mA m^2
  double background_radius = 0.0;   // uT
  Eigen::Vector3d background_fixed = Eigen::Vector3d::Zero();  // uT

  // Per magnet: a finite (cylinder) model, its radius and half height in mm.
  std::array<bool, kMaxDipoles> finite{};
  std::array<double, kMaxDipoles> radius_mm{}, half_height_mm{};
  bool any_finite = false;

  RobustLoss loss = RobustLoss::kNone;
  double loss_scale2 = 9.0;  // delta^2, in whitened units
  bool robust = true;        // apply the loss (off for the plain chi-square and the covariance)

  void decode_moment(const double* x, int j, Eigen::Vector3d* m, Mat32* dm) const {
    const double* p = x + j * dipole_stride + 3;
    if (moment_on_sphere) {
      chart_point(moment_basis[static_cast<std::size_t>(j)], moment_radius, p, m, dm);
    } else {
      *m = Eigen::Vector3d(p[0], p[1], p[2]);
    }
  }
  void decode_background(const double* x, Eigen::Vector3d* b, Mat32* db) const {
    switch (background_model) {
      case BackgroundModel::kFree: *b = Eigen::Vector3d(x + background_offset); break;
      case BackgroundModel::kKnownMagnitude:
        chart_point(background_basis, background_radius, x + background_offset, b, db);
        break;
      case BackgroundModel::kFixed: *b = background_fixed; break;
    }
  }

  // rho(s) and rho'(s) of the chosen loss, s = squared whitened residual norm of one sensor (both losses
  // have rho'' <= 0, so nothing more is needed: see normal_equations).
  void loss_terms(double s, double* rho, double* rho1) const {
    const double d2 = loss_scale2;
    if (loss == RobustLoss::kHuber) {
      if (s <= d2) {
        *rho = s;
        *rho1 = 1.0;
      } else {
        const double r = std::sqrt(s);
        const double d = std::sqrt(d2);
        *rho = 2.0 * d * r - d2;
        *rho1 = d / r;
      }
    } else {  // Cauchy
      const double sum = 1.0 + s / d2;
      const double inv = 1.0 / sum;
      *rho = d2 * std::log1p(s / d2);
      *rho1 = inv;
    }
  }

  // Normal equations of the whitened problem at scaled parameters x, summed sensor by sensor:
  //   H = sum_k Jk~^T Jk~ (lower triangle),  g = sum_k Jk~^T rk~,  cost2 = sum_k rho(|rk|^2)
  // where rk = W_k (B_model - B_k) and, with a robust loss, rk~ and Jk~ are Ceres' corrected residual and
  // Jacobian (Triggs et al.: the Gauss-Newton model then matches rho to second order). With want_h false
  // only cost2 is computed. sum_sq is the unwhitened sum of squared residuals (uT^2).
  template <int NP>
  void normal_equations(const double* x, bool want_h, Eigen::Matrix<double, NP, NP>* H, Eigen::Matrix<double, NP, 1>* g,
                        double* cost2, double* sum_sq) const {
    constexpr int kCols = NP == Eigen::Dynamic ? Eigen::Dynamic : NP;
    using Block = Eigen::Matrix<double, 3, kCols, Eigen::ColMajor, 3, NP == Eigen::Dynamic ? kMaxFitParameters : NP>;
    std::array<Eigen::Vector3d, kMaxDipoles> pos;
    std::array<Eigen::Vector3d, kMaxDipoles> mom;
    std::array<Mat32, kMaxDipoles> dmom;
    for (int j = 0; j < num_dipoles; ++j) {
      const auto ju = static_cast<std::size_t>(j);
      pos[ju] = Eigen::Vector3d(x + j * dipole_stride);
      dmom[ju].setZero();
      decode_moment(x, j, &mom[ju], &dmom[ju]);
    }
    Eigen::Vector3d bg = Eigen::Vector3d::Zero();
    Mat32 dbg = Mat32::Zero();
    decode_background(x, &bg, &dbg);
    if (want_h) {
      H->setZero(num_parameters, num_parameters);
      g->setZero(num_parameters);
    }
    Block jk(3, num_parameters);
    jk.setZero();
    if (background_model == BackgroundModel::kFree) jk.template block<3, 3>(0, background_offset).setIdentity();
    double total = 0.0, raw = 0.0;
    Eigen::Vector3d field;
    Eigen::Matrix3d dB_dd, dB_dm;
    for (int k = 0; k < sensors; ++k) {
      const double w = weight[k];
      if (w == 0.0) continue;
      Eigen::Vector3d b = bg;
      for (int j = 0; j < num_dipoles; ++j) {
        const auto ju = static_cast<std::size_t>(j);
        if (finite[ju]) {
          cylinder_field_jacobian(sensor_mm.col(k) - pos[ju], mom[ju], radius_mm[ju], half_height_mm[ju],
                                  kScaledFieldConstant, &field, want_h ? &dB_dd : nullptr, want_h ? &dB_dm : nullptr);
        } else {
          dipole_field_jacobian_scaled(sensor_mm.col(k) - pos[ju], mom[ju], kScaledFieldConstant, &field,
                                       want_h ? &dB_dd : nullptr, &dB_dm);
        }
        b += field;
        if (NP == 9 || !want_h) continue;  // the 9-parameter path uses dB_dd and dB_dm directly
        const int o = j * dipole_stride;
        jk.template block<3, 3>(0, o) = -dB_dd;
        if (moment_on_sphere) {
          jk.template block<3, 2>(0, o + 3) = dB_dm * dmom[ju];
        } else {
          jk.template block<3, 3>(0, o + 3) = dB_dm;
        }
      }
      const Eigen::Vector3d e = b - measured.col(k);
      raw += e.squaredNorm();
      const double sq = w * w * e.squaredNorm();
      // Robust loss: both losses offered have rho'' <= 0, for which Ceres' residual corrector reduces to
      // scaling residual and Jacobian by sqrt(rho'); the cost term is rho itself.
      double scale = w;
      if (robust && loss != RobustLoss::kNone) {
        double rho = sq, rho1 = 1.0;
        loss_terms(sq, &rho, &rho1);
        total += rho;
        scale = w * std::sqrt(rho1);
      } else {
        total += sq;
      }
      if (!want_h) continue;
      const Eigen::Vector3d r = scale * e;
      if constexpr (NP == 9) {
        // One free dipole and a free background (the paper's fit): J_k = scale [-dB/dd, dB/dm, I], so H and
        // g are built from 3x3 blocks (lower triangle; mirrored below).
        const Eigen::Matrix3d a = -scale * dB_dd;
        const Eigen::Matrix3d m = scale * dB_dm;
        H->template block<3, 3>(0, 0).noalias() += a.transpose() * a;
        H->template block<3, 3>(3, 0).noalias() += m.transpose() * a;
        H->template block<3, 3>(3, 3).noalias() += m.transpose() * m;
        H->template block<3, 3>(6, 0) += scale * a;
        H->template block<3, 3>(6, 3) += scale * m;
        H->template block<3, 3>(6, 6).diagonal().array() += scale * scale;
        g->template segment<3>(0).noalias() += a.transpose() * r;
        g->template segment<3>(3).noalias() += m.transpose() * r;
        g->template segment<3>(6) += scale * r;
      } else {
        if (background_model == BackgroundModel::kKnownMagnitude)
          jk.template block<3, 2>(0, background_offset) = dbg;
        const Block jw = scale * jk;
        H->noalias() += jw.transpose() * jw;
        g->noalias() += jw.transpose() * r;
      }
    }
    if constexpr (NP == 9) {
      if (want_h) H->template triangularView<Eigen::StrictlyUpper>() = H->transpose();
    }
    *cost2 = total;
    if (sum_sq != nullptr) *sum_sq = raw;
  }
};

struct Summary {
  int iterations = 0;
  bool hit_limit = false;
  double final_cost = 0.0;
  double initial_cost = 0.0;
  double untaken_decrease = 0.0;  // chi2 decrease the model predicts for levenberg_marquardt's untaken step
};

using MaxMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFitParameters, kMaxFitParameters>;

// Cholesky factorisation for small fixed sizes, in plain loops: Eigen's LLT runs its generic blocked
// code with dynamic-size inner blocks even for a 9x9 matrix, which made it a fifth of a fit's time.
// For a fixed size the factorisation runs fully unrolled on a local array (the factor stays in
// registers; the solvers' 6x6 and 12x12 factorisations were a fifth of the several-magnet fit), and the
// reciprocal pivots are kept so that solves multiply. Same interface as the part of Eigen::LLT that
// TinySolver uses (compute, solve, info), plus the forward half of a solve and the inverse.
template <int NP>
class SmallCholesky {
 public:
  using Square = Eigen::Matrix<double, NP, NP>;
  using Vector = Eigen::Matrix<double, NP, 1>;
  SmallCholesky& compute(const Square& a) {
    if constexpr (NP != Eigen::Dynamic) {
      if (compute_unrolled(a)) return *this;
    }
    return compute_in_place(a);  // a dynamic size, or a failed factorisation (its partial factor as before)
  }
  Eigen::ComputationInfo info() const { return ok_ ? Eigen::Success : Eigen::NumericalIssue; }
  // y = L^-1 b (b may have several columns)
  template <typename M>
  M solve_lower(const M& b) const {
    const int n = size(l_);
    M y = b;
    for (Eigen::Index c = 0; c < y.cols(); ++c)
      for (int i = 0; i < n; ++i) {
        double v = y(i, c);
        for (int k = 0; k < i; ++k) v -= l_(i, k) * y(k, c);
        y(i, c) = v * inv_[i];
      }
    return y;
  }
  // x = L^-T b (b may have several columns)
  template <typename M>
  M solve_upper(const M& b) const {
    const int n = size(l_);
    M x = b;
    for (Eigen::Index c = 0; c < x.cols(); ++c)
      for (int i = n - 1; i >= 0; --i) {
        double v = x(i, c);
        for (int k = i + 1; k < n; ++k) v -= l_(k, i) * x(k, c);
        x(i, c) = v * inv_[i];
      }
    return x;
  }
  // Smallest pivot^2.
  double min_pivot2() const { return ok_ ? l_.diagonal().array().square().minCoeff() : 0.0; }
  // x = (L L^T)^-1 b
  Vector solve(const Vector& b) const {
    if constexpr (NP != Eigen::Dynamic) return solve_unrolled(b);
    const int n = size(l_);
    Vector x = solve_lower(b);
    for (int i = n - 1; i >= 0; --i) {
      double v = x[i];
      for (int k = i + 1; k < n; ++k) v -= l_(k, i) * x[k];
      x[i] = v * inv_[i];
    }
    return x;
  }
  // (L L^T)^-1 = L^-T L^-1, through the triangular inverse.
  template <typename Out>
  void inverse(Out* out) const {
    const int n = size(l_);
    Square li = Square::Zero(n, n);
    for (int j = 0; j < n; ++j) {
      li(j, j) = inv_[j];
      for (int i = j + 1; i < n; ++i) {
        double v = 0.0;
        for (int k = j; k < i; ++k) v -= l_(i, k) * li(k, j);
        li(i, j) = v * inv_[i];
      }
    }
    out->resize(n, n);
    for (int j = 0; j < n; ++j)
      for (int i = j; i < n; ++i) {
        double v = 0.0;
        for (int k = i; k < n; ++k) v += li(k, i) * li(k, j);
        (*out)(i, j) = v;
        (*out)(j, i) = v;
      }
  }
  const Square& lower() const { return l_; }
  // 1 / L(i, i), as the solves use it.
  double inverse_pivot(int i) const { return inv_[i]; }
  // Smallest pivot^2 relative to the largest diagonal of the factored matrix: ~0 means rank-deficient.
  double relative_min_pivot(const Square& a) const {
    const double max_diag = a.diagonal().maxCoeff();
    return ok_ && max_diag > 0 ? l_.diagonal().array().square().minCoeff() / max_diag : 0.0;
  }

 private:
  // The factor in l_ (lower triangle; the upper keeps a's entries), column by column. On a non-positive
  // pivot it stops there, leaving the columns done factored.
  SmallCholesky& compute_in_place(const Square& a) {
    const int n = size(a);
    l_ = a;
    inv_.resize(n);
    ok_ = true;
    for (int j = 0; j < n; ++j) {
      double d = l_(j, j);
      for (int k = 0; k < j; ++k) d -= l_(j, k) * l_(j, k);
      if (!(d > 0.0)) {
        ok_ = false;
        return *this;
      }
      const double root = std::sqrt(d), inv = root * (1.0 / d);  // sqrt and division side by side
      l_(j, j) = root;
      inv_[j] = inv;
      for (int i = j + 1; i < n; ++i) {
        double v = l_(i, j);
        for (int k = 0; k < j; ++k) v -= l_(i, k) * l_(j, k);
        l_(i, j) = v * inv;
      }
    }
    return *this;
  }
  // The same arithmetic in the same order (so the same factor, bit for bit), on a local array the
  // compiler unrolls and keeps in registers (only l_'s lower triangle is written); false, with l_
  // untouched, on a non-positive pivot. The pivot's reciprocal is sqrt(d) / d, not 1 / sqrt(d): the
  // chain from one column to the next is then one square root or division, not both.
  bool compute_unrolled(const Square& a) {
    constexpr auto n = static_cast<std::size_t>(NP);
    double l[n][n];
    double inv[n];
#pragma GCC unroll 16
    for (int j = 0; j < NP; ++j) {
      double d = a(j, j);
#pragma GCC unroll 16
      for (int k = 0; k < j; ++k) d -= l[j][k] * l[j][k];
      if (!(d > 0.0)) return false;
      const double root = std::sqrt(d);
      l[j][j] = root;
      inv[j] = root * (1.0 / d);  // 1 / root, with the division beside the square root, not after it
#pragma GCC unroll 16
      for (int i = j + 1; i < NP; ++i) {
        double v = a(i, j);
#pragma GCC unroll 16
        for (int k = 0; k < j; ++k) v -= l[i][k] * l[j][k];
        l[i][j] = v * inv[j];
      }
    }
#pragma GCC unroll 16
    for (int j = 0; j < NP; ++j) {
      inv_[j] = inv[j];
#pragma GCC unroll 16
      for (int i = j; i < NP; ++i) l_(i, j) = l[i][j];
    }
    ok_ = true;
    return true;
  }
  // solve() for a fixed size: the same arithmetic on a local vector, unrolled.
  Vector solve_unrolled(const Vector& b) const {
    constexpr auto n = static_cast<std::size_t>(NP);
    double x[n];
#pragma GCC unroll 16
    for (int i = 0; i < NP; ++i) {
      double v = b[i];
#pragma GCC unroll 16
      for (int k = 0; k < i; ++k) v -= l_(i, k) * x[k];
      x[i] = v * inv_[i];
    }
#pragma GCC unroll 16
    for (int i = NP - 1; i >= 0; --i) {
      double v = x[i];
#pragma GCC unroll 16
      for (int k = i + 1; k < NP; ++k) v -= l_(k, i) * x[k];
      x[i] = v * inv_[i];
    }
    Vector out;
#pragma GCC unroll 16
    for (int i = 0; i < NP; ++i) out[i] = x[i];
    return out;
  }
  template <typename M>
  static int size(const M& m) {
    if constexpr (NP == Eigen::Dynamic) {
      return static_cast<int>(m.rows());
    } else {
      return NP;
    }
  }
  Square l_;
  Vector inv_;
  bool ok_ = false;
};

// What the fit reports beyond the parameters: plain (non-robust) chi-square, unwhitened sum of squared
// residuals (uT^2) and the inverse of the information matrix J^T J in the solver's scaled parameters.
struct Information {
  double chi2 = 0.0;
  double sum_sq = 0.0;
  bool invertible = false;
  MaxMat inverse;
};

class SolverBase {
 public:
  virtual ~SolverBase() = default;
  virtual Summary solve(double* x) = 0;
  // Information at x. reuse_last: x is the point solve() just returned and the loss is plain least
  // squares, so the last evaluations can stand in for a new one (see Solver::information).
  virtual void information(const double* x, bool reuse_last, bool want_inverse, Information* out) = 0;
};

// TinySolver's options from the fit's (any TinySolver instantiation).
template <typename Tiny>
void configure_tiny_solver(const DipoleFitOptions& o, Tiny* tiny) {
  tiny->options.max_num_iterations = o.max_iterations + 1;        // TinySolver counts from 1
  tiny->options.function_tolerance = 0.5 * o.function_tolerance;  // its cost is chi2 / 2
  tiny->options.parameter_tolerance = o.parameter_tolerance;
  tiny->options.gradient_tolerance = o.gradient_tolerance;
  tiny->options.cost_threshold = 0.0;
}

// A TinySolver run's summary as the fit reports it.
template <typename Tiny>
Summary summary_of(const typename Tiny::Summary& s) {
  Summary out;
  out.iterations = s.iterations;
  out.hit_limit = s.status == Tiny::HIT_MAX_ITERATIONS;
  out.final_cost = s.final_cost;
  out.initial_cost = s.initial_cost;
  return out;
}

// Levenberg-Marquardt on a problem given by its normal equations (the reduced, Kaufman, system of the
// variable-projection solvers): the method of ceres::TinySolver (Jacobi scaling fixed at the first
// point, Nielsen's damping update as in Madsen, Nielsen and Tingleff 2004, sec. 3.2, the same
// termination tests), but fed H and the gradient directly: TinySolver takes a
// residual vector and Jacobian, so the solvers had to hand it a compressed (NP + 1) x NP system built
// from a Cholesky factor of H, which it multiplied back out every evaluation.
//   f.cost(x)                    -> cost2 = |r|^2 at x (infinite where the model is not valid there)
//   f.normal(x, &h, &grad, &c2)  -> false when x cannot be used; else h = J^T J, grad = J^T r, c2 = |r|^2
// LinearSolver: compute(A), solve(b) (the damped, scaled system; as TinySolver's).
// With untaken_step, one more termination test: the predicted decrease (below). When it ends the run,
// *untaken_step is the step it did not take (else zero), Summary::untaken_decrease its predicted chi2
// decrease, and *xp is the last evaluated point: a caller that can move its linear parameters with the
// step (the full Gauss-Newton step) takes it without evaluating.
struct LmSettings {
  int max_num_iterations = 51;
  double function_tolerance = 0.0, parameter_tolerance = 0.0, gradient_tolerance = 0.0;
  double initial_trust_region_radius = 1e4;
};
inline LmSettings lm_settings(const DipoleFitOptions& o) {
  LmSettings s;
  s.max_num_iterations = o.max_iterations + 1;        // counted from 1, as TinySolver
  s.function_tolerance = 0.5 * o.function_tolerance;  // on cost2 / 2
  s.parameter_tolerance = o.parameter_tolerance;
  s.gradient_tolerance = o.gradient_tolerance;
  return s;
}

template <int NP, typename LinearSolver, typename F>
Summary levenberg_marquardt(const LmSettings& o, F& f, LinearSolver& solver, Eigen::Matrix<double, NP, 1>* xp,
                            Eigen::Matrix<double, NP, 1>* untaken_step = nullptr) {
  using Vec = Eigen::Matrix<double, NP, 1>;
  using Sq = Eigen::Matrix<double, NP, NP>;
  Vec& x = *xp;
  Vec scaling = Vec::Ones(), g = Vec::Zero(), grad;
  Sq jtj = Sq::Zero(), h;
  double cost = 0.0, gradient_max = 0.0;
  bool first = true;
  // At x: the scaled normal equations jtj = S H S, g = -S grad (S = diag 1 / (1 + |J column|), from the
  // first point). A point that cannot be used leaves the last ones in place (as TinySolver does).
  auto update = [&]() {
    double cost2 = 0.0;
    if (!f.normal(x.data(), &h, &grad, &cost2)) return;
    if (first) scaling = (1.0 + h.diagonal().array().max(0.0).sqrt()).inverse().matrix();
    first = false;
    jtj.noalias() = scaling.asDiagonal() * h * scaling.asDiagonal();
    g = -scaling.cwiseProduct(grad);
    gradient_max = g.cwiseAbs().maxCoeff();
    cost = 0.5 * cost2;
  };
  Summary s;
  if (untaken_step != nullptr) untaken_step->setZero();
  update();
  s.initial_cost = s.final_cost = cost;
  if (gradient_max < o.gradient_tolerance) return s;
  double u = 1.0 / o.initial_trust_region_radius, v = 2.0;
  bool model_confirmed = false;  // the last step was accepted and did about what the model predicted
  s.hit_limit = true;
  for (s.iterations = 1; s.iterations < o.max_num_iterations; ++s.iterations) {
    Sq damped = jtj;
    for (int i = 0; i < NP; ++i) damped(i, i) += u * std::clamp(jtj(i, i), 1e-6, 1e32);
    solver.compute(damped);
    const Vec step = solver.solve(g);
    const Vec dx = scaling.cwiseProduct(step);
    const double tolerance = o.parameter_tolerance * (x.norm() + o.parameter_tolerance);
    if (dx.norm() < tolerance) {
      s.hit_limit = false;
      break;
    }
    // The chi-square decrease the model predicts for this step. Below the function tolerance the step
    // is the last one: the evaluation at x + dx would only confirm that it changed the chi-square by less
    // than the tolerance, and stop there (LM converges quadratically here: x + dx is within ~1e-4 sigma of
    // the minimum, x within sqrt(tolerance) = 0.07 sigma). Only when the last step confirmed the model
    // (accepted, rho > 0.5): after a rejection, damping alone can make the prediction small.
    const double model_change = step.dot(2.0 * g - jtj * step);
    if (untaken_step != nullptr && model_confirmed && model_change < o.function_tolerance) {
      *untaken_step = dx;
      s.untaken_decrease = model_change;
      s.hit_limit = false;
      break;
    }
    const Vec x_new = x + dx;
    const double cost_new2 = f.cost(x_new.data());
    const double cost_change = 2.0 * cost - cost_new2;
    const double rho = cost_change / model_change;
    model_confirmed = rho > 0.5;
    if (rho > 0) {
      x = x_new;
      if (std::abs(cost_change) < o.function_tolerance) {
        cost = 0.5 * cost_new2;
        s.hit_limit = false;
        break;
      }
      update();
      if (gradient_max < o.gradient_tolerance) {
        s.hit_limit = false;
        break;
      }
      const double t = 2.0 * rho - 1.0;
      u *= std::max(1.0 / 3.0, 1.0 - t * t * t);
      v = 2.0;
    } else {
      if (std::abs(cost_change) < o.function_tolerance) {
        s.hit_limit = false;
        break;
      }
      u *= v;
      v *= 2.0;
    }
  }
  s.final_cost = cost;
  return s;
}

// The solvers (one translation unit each). All keep a pointer to *problem, which outlives them.
// Levenberg-Marquardt on all parameters (any model, robust losses).
std::unique_ptr<SolverBase> make_full_solver(const Problem* problem, const DipoleFitOptions& options);
// Variable projection for free moments, free or fixed background, plain least squares (any N).
std::unique_ptr<SolverBase> make_varpro_solver(const Problem* problem, const DipoleFitOptions& options);
// Its specialisation for one dipole (the paper's fit), background eliminated in closed form.
std::unique_ptr<SolverBase> make_single_dipole_solver(const Problem* problem, const DipoleFitOptions& options);

}  // namespace magtrack::fit_detail
