// DipoleFit implementation: parameter layout, residual/Jacobian kernel, TinySolver driver, covariance.

// Eigen sends any product with rows + cols + depth >= 20 to its blocked GEMM, whose packing overhead
// is most of the run time for the 9x10 and 9x3 products of a small fit (measured: 3x slower). Raise the
// threshold for this translation unit, whose matrices are all at most 28 wide. Must precede Eigen.
#define EIGEN_GEMM_TO_COEFFBASED_THRESHOLD 64
#include "magtrack/dipole_fit.hpp"

#include <ceres/tiny_solver.h>
#include <fmt/format.h>

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

#include "magtrack/error.hpp"

namespace magtrack {
namespace {

// Internal scaled units: mm, mA m^2, uT (the dipole constant becomes kScaledFieldConstant = 1e5).
constexpr double kLengthScale = 1e3;  // m -> mm
constexpr double kMomentScale = 1e3;  // A m^2 -> mA m^2
constexpr double kFieldScale = 1e6;   // T -> uT

using Mat32 = Eigen::Matrix<double, 3, 2>;

// An orthonormal basis (u0, e1, e2) around a direction, for the 2-parameter tangent-plane chart.
Eigen::Matrix3d tangent_basis(const Eigen::Vector3d& direction) {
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
void chart_point(const Eigen::Matrix3d& basis, double radius, const double* ab, Eigen::Vector3d* v, Mat32* dv) {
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

// Everything the residual kernel needs, sized once at construction (no allocation per frame).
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
        dipole_field_jacobian_scaled(sensor_mm.col(k) - pos[ju], mom[ju], kScaledFieldConstant, &field,
                                     want_h ? &dB_dd : nullptr, &dB_dm);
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
};

using MaxMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFitParameters, kMaxFitParameters>;

// Cholesky factorisation for small fixed sizes, in plain loops: Eigen's LLT runs its generic blocked
// code with dynamic-size inner blocks even for a 9x9 matrix, which made it a fifth of a fit's time.
// Loop bounds are compile-time constants for fixed sizes (fully unrolled), and the reciprocal pivots are
// kept so that solves multiply. Same interface as the part of Eigen::LLT that TinySolver uses (compute,
// solve, info), plus the forward half of a solve and the inverse.
template <int NP>
class SmallCholesky {
 public:
  using Square = Eigen::Matrix<double, NP, NP>;
  using Vector = Eigen::Matrix<double, NP, 1>;
  SmallCholesky& compute(const Square& a) {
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
      d = std::sqrt(d);
      l_(j, j) = d;
      const double inv = 1.0 / d;
      inv_[j] = inv;
      for (int i = j + 1; i < n; ++i) {
        double v = l_(i, j);
        for (int k = 0; k < j; ++k) v -= l_(i, k) * l_(j, k);
        l_(i, j) = v * inv;
      }
    }
    return *this;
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
  // Smallest pivot^2 relative to the largest diagonal of the factored matrix: ~0 means rank-deficient.
  double relative_min_pivot(const Square& a) const {
    const double max_diag = a.diagonal().maxCoeff();
    return ok_ && max_diag > 0 ? l_.diagonal().array().square().minCoeff() / max_diag : 0.0;
  }

 private:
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

// TinySolver driver. TinySolver forms J^T J and J^T r from the residual vector it is given; handing it
// the 3K residuals directly makes it multiply dynamic-size matrices, which dominates the cost of a small
// fit. Instead the functor hands it an equivalent (P + 1)-residual system built from the normal
// equations: with H = L L^T (Cholesky), y = L^-1 g,
//   r_c = [y; sqrt(cost2 - |y|^2)],  J_c = [L^T; 0]
// so that J_c^T J_c = H, J_c^T r_c = g and |r_c|^2 = cost2: every quantity Levenberg-Marquardt uses is
// unchanged, and all of TinySolver's arithmetic becomes fixed-size.
template <int NP>
class Solver final : public SolverBase {
 public:
  using Square = Eigen::Matrix<double, NP, NP>;
  using Vector = Eigen::Matrix<double, NP, 1>;
  struct Cost {
    using Scalar = double;
    enum { NUM_RESIDUALS = NP == Eigen::Dynamic ? Eigen::Dynamic : NP + 1, NUM_PARAMETERS = NP };
    const Problem* problem;
    mutable Square h;
    mutable Vector g;
    mutable Vector y;
    mutable SmallCholesky<NP> llt;
    // The last evaluation with a Jacobian (h holds its H) and the last evaluation of any kind.
    mutable Vector h_x, e_x;
    mutable double h_cost2 = 0.0, h_raw = 0.0, e_cost2 = 0.0, e_raw = 0.0;
    mutable bool h_valid = false;
    int NumResiduals() const { return problem->num_parameters + 1; }
    int NumParameters() const { return problem->num_parameters; }
    bool operator()(const double* x, double* r, double* J) const {
      const int np = problem->num_parameters;
      double cost2 = 0.0, raw = 0.0;
      problem->template normal_equations<NP>(x, J != nullptr, &h, &g, &cost2, &raw);
      e_x = Eigen::Map<const Vector>(x, np);
      e_cost2 = cost2;
      e_raw = raw;
      if (J != nullptr) {
        h_x = e_x;
        h_cost2 = cost2;
        h_raw = raw;
        h_valid = true;
      }
      if (J == nullptr) {
        for (int i = 0; i < np; ++i) r[i] = 0.0;
        r[np] = std::sqrt(cost2);
        return std::isfinite(cost2);
      }
      llt.compute(h);
      if (llt.info() != Eigen::Success) {
        // Rank-deficient information (an unobservable direction): regularise just enough to factor.
        const double scale = std::max(h.diagonal().cwiseAbs().maxCoeff(), 1e-300);
        h.diagonal().array() += 1e-12 * scale;
        llt.compute(h);
      }
      y = llt.solve_lower(g);
      const auto& l = llt.lower();
      for (int c = 0; c < np; ++c) {
        for (int i = 0; i < np; ++i) J[i + c * (np + 1)] = i <= c ? l(c, i) : 0.0;
        J[np + c * (np + 1)] = 0.0;
        r[c] = y[c];
      }
      r[np] = std::sqrt(std::max(0.0, cost2 - y.squaredNorm()));
      return llt.info() == Eigen::Success && std::isfinite(cost2);
    }
  };
  using Tiny = ceres::TinySolver<Cost, SmallCholesky<NP>>;

  Solver(const Problem* problem, const DipoleFitOptions& o) {
    const int np = problem->num_parameters;
    cost_.problem = problem;
    cost_.h.setZero(np, np);
    cost_.g.setZero(np);
    cost_.y.setZero(np);
    cost_.llt.compute(Square::Identity(np, np));
    cost_.h_x.setZero(np);
    cost_.e_x.setZero(np);
    tiny_.options.max_num_iterations = o.max_iterations + 1;        // TinySolver counts from 1
    tiny_.options.function_tolerance = 0.5 * o.function_tolerance;  // its cost is chi2 / 2
    tiny_.options.parameter_tolerance = o.parameter_tolerance;
    tiny_.options.gradient_tolerance = o.gradient_tolerance;
    tiny_.options.cost_threshold = 0.0;
    params_.setZero(np);
  }

  Summary solve(double* x) override {
    const int np = cost_.problem->num_parameters;
    for (int i = 0; i < np; ++i) params_[i] = x[i];
    cost_.h_valid = false;
    const auto& s = tiny_.Solve(cost_, &params_);
    for (int i = 0; i < np; ++i) x[i] = params_[i];
    Summary out;
    out.iterations = s.iterations;
    out.hit_limit = s.status == Tiny::HIT_MAX_ITERATIONS;
    out.final_cost = s.final_cost;
    out.initial_cost = s.initial_cost;
    return out;
  }

  // After solve(), TinySolver has already evaluated the final point: with a Jacobian when its last
  // accepted step was followed by an update, else only its cost, one step (whose chi-square change was
  // below function_tolerance, i.e. a small fraction of a sigma) after the last Jacobian. Either way the
  // chi-square is exact, and the information matrix is that of the final point or of a point a small
  // fraction of a sigma away, which changes the covariance negligibly; only otherwise is it recomputed.
  void information(const double* x, bool reuse_last, bool want_inverse, Information* out) override {
    const int np = cost_.problem->num_parameters;
    const Eigen::Map<const Vector> xv(x, np);
    bool have = false;
    if (reuse_last && cost_.h_valid) {
      if (cost_.h_x == xv) {
        out->chi2 = cost_.h_cost2;
        out->sum_sq = cost_.h_raw;
        have = true;
      } else if (cost_.e_x == xv) {
        out->chi2 = cost_.e_cost2;
        out->sum_sq = cost_.e_raw;
        have = true;
      }
    }
    if (!have) cost_.problem->template normal_equations<NP>(x, true, &cost_.h, &cost_.g, &out->chi2, &out->sum_sq);
    out->invertible = false;
    if (!want_inverse) return;
    chol_.compute(cost_.h);
    if (chol_.relative_min_pivot(cost_.h) < 1e-14) return;
    chol_.inverse(&out->inverse);
    out->invertible = true;
  }

 private:
  Cost cost_;
  SmallCholesky<NP> chol_;
  Tiny tiny_;
  typename Tiny::Parameters params_;
};

// Variable projection (Golub and Pereyra 1973, with Kaufman's 1975 Jacobian) for the models in which the
// moments and the background enter linearly: free moments, free or fixed background, plain least
// squares. For given magnet positions p the model is B_k = sum_j M_kj(p) m_j + B0, linear in
// theta = (m_1..m_N, B0), so theta*(p) is a small weighted linear least-squares solve (its normal matrix
// G = sum_k w_k^2 A_k^T A_k, A_k = [M_k1 .. M_kN I]) and Levenberg-Marquardt (TinySolver, through the same
// compressed normal-equation system as Solver) runs on the 3N positions alone. Kaufman's reduced
// Gauss-Newton matrix is the Schur complement of the full J^T J in theta, and the reduced gradient is the
// exact gradient of the projected cost, so the minimiser is that of the full problem (same estimator,
// same precision) while the moments and background are optimal at every step: fewer iterations, and
// 3N-sized solver algebra. The full covariance is the inverse of the full J^T J at the end.
template <int N, bool kFreeBackground>
class VarProSolver final : public SolverBase {
 public:
  static constexpr int NP = 3 * N;                            // nonlinear: positions
  static constexpr int NL = 3 * N + (kFreeBackground ? 3 : 0);  // linear: moments, background
  static constexpr int NF = NP + NL;
  using VecP = Eigen::Matrix<double, NP, 1>;
  using SqP = Eigen::Matrix<double, NP, NP>;
  using VecL = Eigen::Matrix<double, NL, 1>;
  using SqL = Eigen::Matrix<double, NL, NL>;
  using MatPL = Eigen::Matrix<double, NP, NL>;

  // The linear stage at one set of positions: G, its factor, theta*(p), the cost at (p, theta*).
  struct Linear {
    VecP p = VecP::Zero();
    SqL G = SqL::Identity();
    SmallCholesky<NL> chol;
    VecL theta = VecL::Zero();
    double cost2 = 0.0, raw = 0.0;
    bool ok = false;
  };

  struct Cost {
    using Scalar = double;
    enum { NUM_RESIDUALS = NP + 1, NUM_PARAMETERS = NP };
    VarProSolver* solver;
    int NumResiduals() const { return NP + 1; }
    int NumParameters() const { return NP; }
    bool operator()(const double* x, double* r, double* J) const { return solver->evaluate(x, r, J); }
  };
  using Tiny = ceres::TinySolver<Cost, SmallCholesky<NP>>;

  VarProSolver(const Problem* problem, const DipoleFitOptions& o) : problem_(problem) {
    const auto slots = static_cast<std::size_t>(problem->sensors * N);
    slots_.resize(slots);
    e_.resize(static_cast<std::size_t>(problem->sensors));
    cost_.solver = this;
    for (Linear& l : lin_) l.chol.compute(SqL::Identity());
    tiny_.options.max_num_iterations = o.max_iterations + 1;        // TinySolver counts from 1
    tiny_.options.function_tolerance = 0.5 * o.function_tolerance;  // its cost is chi2 / 2
    tiny_.options.parameter_tolerance = o.parameter_tolerance;
    tiny_.options.gradient_tolerance = o.gradient_tolerance;
    tiny_.options.cost_threshold = 0.0;
  }

  Summary solve(double* x) override {
    VecP p;
    for (int j = 0; j < N; ++j)
      for (int i = 0; i < 3; ++i) p[3 * j + i] = x[6 * j + i];
    eval_valid_ = false;
    jac_valid_ = false;
    params_ = p;
    const auto& s = tiny_.Solve(cost_, &params_);
    const Linear* lin = nullptr;
    if (eval_valid_ && cur().p == params_) {
      lin = &cur();
    } else if (jac_valid_ && jac().p == params_) {
      lin = &jac();
    } else {
      linear_stage(params_.data());
      lin = &cur();
    }
    for (int j = 0; j < N; ++j)
      for (int i = 0; i < 3; ++i) {
        x[6 * j + i] = params_[3 * j + i];
        x[6 * j + 3 + i] = lin->theta[3 * j + i];
      }
    if constexpr (kFreeBackground)
      for (int i = 0; i < 3; ++i) x[6 * N + i] = lin->theta[3 * N + i];
    Summary out;
    out.iterations = s.iterations;
    out.hit_limit = s.status == Tiny::HIT_MAX_ITERATIONS;
    out.final_cost = s.final_cost;
    out.initial_cost = s.initial_cost;
    return out;
  }

  // Full-problem information at x (old layout: per dipole position, moment; then B0). reuse_last: x is
  // what solve() returned; the last Jacobian evaluation stands in for it (see Solver::information).
  void information(const double* x, bool reuse_last, bool want_inverse, Information* out) override {
    VecP p;
    VecL theta;
    for (int j = 0; j < N; ++j)
      for (int i = 0; i < 3; ++i) {
        p[3 * j + i] = x[6 * j + i];
        theta[3 * j + i] = x[6 * j + 3 + i];
      }
    if constexpr (kFreeBackground)
      for (int i = 0; i < 3; ++i) theta[3 * N + i] = x[6 * N + i];
    const Linear* lin = nullptr;
    if (reuse_last && jac_valid_) {
      if (jac().p == p) {
        out->chi2 = jac().cost2;
        out->sum_sq = jac().raw;
        lin = &jac();
      } else if (eval_valid_ && cur().p == p) {
        out->chi2 = cur().cost2;
        out->sum_sq = cur().raw;
        lin = &jac();
      }
    }
    if (lin == nullptr) {
      // At the given moments and background (the truth, for the Cramer-Rao bound), not theta*(p).
      linear_stage(p.data());
      residuals(theta, &out->chi2, &out->sum_sq);
      jacobian_stage(theta, &jac_hpp_, &jac_hpl_, &grad_);
      eval_valid_ = false;  // e_ now holds the residuals at theta, not theta*
      jac_valid_ = false;
      lin = &cur();
    }
    out->invertible = false;
    if (want_inverse) full_inverse(*lin, out);
  }

  // Inverse of the full J^T J = [Hpp Hpl; Hpl^T G] (jac_hpp_, jac_hpl_ and lin's G) by blocks, with
  // S = Hpp - Hpl G^-1 Hpl^T (Kaufman's matrix):
  //   C_pp = S^-1,  C_lp = -G^-1 Hpl^T S^-1,  C_ll = G^-1 + G^-1 Hpl^T S^-1 Hpl G^-1
  // into the old layout (per dipole position, moment; then B0). Singular (an unobservable direction)
  // when a pivot^2 of the elimination falls below 1e-14 of the largest diagonal.
  void full_inverse(const Linear& lin, Information* out) {
    using MatLP = Eigen::Matrix<double, NL, NP>;
    if (!lin.ok) return;
    const MatLP z = lin.chol.solve_lower(MatLP(jac_hpl_.transpose()));
    SqP s = jac_hpp_;
    s.noalias() -= z.transpose() * z;
    SmallCholesky<NP> cs;
    cs.compute(s);
    const double max_diag = std::max(jac_hpp_.diagonal().maxCoeff(), lin.G.diagonal().maxCoeff());
    if (cs.info() != Eigen::Success || !(max_diag > 0) ||
        std::min(cs.min_pivot2(), lin.chol.min_pivot2()) < 1e-14 * max_diag)
      return;
    SqP cpp;
    cs.inverse(&cpp);
    const MatLP gz = lin.chol.solve_upper(z);  // G^-1 Hpl^T
    const MatLP clp = -gz * cpp;
    SqL cll;
    lin.chol.inverse(&cll);
    cll.noalias() -= clp * gz.transpose();
    auto pos = [](int a) { return 6 * (a / 3) + a % 3; };
    auto lin_index = [](int a) { return a < 3 * N ? 6 * (a / 3) + 3 + a % 3 : 6 * N + (a - 3 * N); };
    out->inverse.resize(NF, NF);
    for (int a = 0; a < NP; ++a) {
      for (int b = 0; b < NP; ++b) out->inverse(pos(a), pos(b)) = cpp(a, b);
      for (int b = 0; b < NL; ++b) {
        out->inverse(lin_index(b), pos(a)) = clp(b, a);
        out->inverse(pos(a), lin_index(b)) = clp(b, a);
      }
    }
    for (int a = 0; a < NL; ++a)
      for (int b = 0; b < NL; ++b) out->inverse(lin_index(a), lin_index(b)) = cll(a, b);
    out->invertible = true;
  }

  // TinySolver's functor body (see Solver::Cost for the compressed system).
  bool evaluate(const double* x, double* r, double* J) {
    if (!(eval_valid_ && cur().p == Eigen::Map<const VecP>(x))) linear_stage(x);
    const Linear& lin = cur();
    const double cost2 = lin.cost2;
    if (J == nullptr || !lin.ok) {
      for (int i = 0; i < NP; ++i) r[i] = 0.0;
      r[NP] = lin.ok ? std::sqrt(cost2) : std::numeric_limits<double>::infinity();
      if (J != nullptr)
        for (int i = 0; i < NP * (NP + 1); ++i) J[i] = 0.0;
      return lin.ok;
    }
    jacobian_stage(lin.theta, &jac_hpp_, &jac_hpl_, &grad_);
    // Schur complement in theta: Hred = Hpp - Hpl G^-1 Hpl^T.
    // With G = L L^T and Z = L^-1 Hpl^T: Hred = Hpp - Z^T Z.
    const Eigen::Matrix<double, NL, NP> z = lin.chol.solve_lower(Eigen::Matrix<double, NL, NP>(jac_hpl_.transpose()));
    SqP hred = jac_hpp_;
    hred.noalias() -= z.transpose() * z;
    llt_.compute(hred);
    if (llt_.info() != Eigen::Success) {
      const double scale = std::max(hred.diagonal().cwiseAbs().maxCoeff(), 1e-300);
      hred.diagonal().array() += 1e-12 * scale;
      llt_.compute(hred);
    }
    const VecP y = llt_.solve_lower(grad_);
    const auto& l = llt_.lower();
    for (int c = 0; c < NP; ++c) {
      for (int i = 0; i < NP; ++i) J[i + c * (NP + 1)] = i <= c ? l(c, i) : 0.0;
      J[NP + c * (NP + 1)] = 0.0;
      r[c] = y[c];
    }
    r[NP] = std::sqrt(std::max(0.0, cost2 - y.squaredNorm()));
    jac_i_ = cur_i_;
    jac_valid_ = true;
    return llt_.info() == Eigen::Success && std::isfinite(cost2);
  }

 private:
  // Per sensor and dipole, d = sensor - magnet (mm) and the radial factors of
  //   M = dB/dm = c5 d d^T - cr3 I,   c5 = 3c/r^5, cr3 = c/r^3
  // Every product the fit needs has a closed form in d, m and these scalars (M^2 = cr3^2 (3 d d^T / r^2 + I),
  // and see jacobian_stage), far cheaper than 3x3 matrix products.
  struct Slot {
    Eigen::Vector3d d;
    double c5, cr3, i2, r2;
  };

  static Eigen::Matrix3d moment_matrix(const Slot& s) {
    Eigen::Matrix3d m = (s.c5 * s.d) * s.d.transpose();
    m.diagonal().array() -= s.cr3;
    return m;
  }

  // Symmetric 3x3 accumulator: sum of f d d^T, in its 6 distinct entries.
  struct SymSum {
    double xx = 0, xy = 0, xz = 0, yy = 0, yz = 0, zz = 0;
    void add(double f, const double* dd) {
      xx += f * dd[0];
      xy += f * dd[1];
      xz += f * dd[2];
      yy += f * dd[3];
      yz += f * dd[4];
      zz += f * dd[5];
    }
    Eigen::Matrix3d matrix() const {
      Eigen::Matrix3d m;
      m << xx, xy, xz, xy, yy, yz, xz, yz, zz;
      return m;
    }
  };

  // One dipole: every block of G is sum_k f_k d d^T + g_k I with scalar f_k, g_k (M^2 = cr3^2 (3 d d^T/r^2
  // + I)), so the loop accumulates scalars only (kept in registers) and the blocks are built once.
  void linear_sums_one(const double* x, SqL* g, VecL* h) {
    const Problem& pb = *problem_;
    constexpr double c = kScaledFieldConstant;
    SymSum smm, smb;
    double tmm = 0.0, tmb = 0.0, wsum = 0.0;
    Eigen::Vector3d hm = Eigen::Vector3d::Zero(), bsum = Eigen::Vector3d::Zero();
    const Eigen::Vector3d p(x);
    for (int k = 0; k < pb.sensors; ++k) {
      const double w = pb.weight[k];
      if (w == 0.0) continue;
      const double ww = w * w;
      Eigen::Vector3d b = pb.measured.col(k);
      if constexpr (!kFreeBackground) b -= pb.background_fixed;
      Slot& s = slots_[static_cast<std::size_t>(k)];
      s.d = pb.sensor_mm.col(k) - p;
      const Eigen::Vector3d& d = s.d;
      const double dd[6] = {d.x() * d.x(), d.x() * d.y(), d.x() * d.z(), d.y() * d.y(), d.y() * d.z(), d.z() * d.z()};
      s.r2 = dd[0] + dd[3] + dd[5];
      s.i2 = 1.0 / s.r2;
      s.cr3 = c * s.i2 * std::sqrt(s.i2);
      s.c5 = 3.0 * s.cr3 * s.i2;
      const double wc5 = ww * s.c5, wcr3 = ww * s.cr3;
      smm.add(wcr3 * s.c5, dd);
      tmm += wcr3 * s.cr3;
      smb.add(wc5, dd);
      tmb += wcr3;
      hm += (wc5 * d.dot(b)) * d - wcr3 * b;
      wsum += ww;
      bsum += ww * b;
    }
    g->template block<3, 3>(0, 0) = smm.matrix();
    g->template block<3, 3>(0, 0).diagonal().array() += tmm;
    h->template segment<3>(0) = hm;
    if constexpr (kFreeBackground) {
      g->template block<3, 3>(3, 0) = smb.matrix();
      g->template block<3, 3>(3, 0).diagonal().array() -= tmb;
      g->template block<3, 3>(0, 3) = g->template block<3, 3>(3, 0);
      g->template block<3, 3>(3, 3) = Eigen::Matrix3d::Identity() * wsum;
      h->template segment<3>(3) = bsum;
    }
  }

  // Pass 1 at positions x: the slots, G and A^T W b, theta*, residuals. Fills cur_.
  void linear_stage(const double* x) {
    const Problem& pb = *problem_;
    if (cur_i_ == jac_i_) cur_i_ = 1 - jac_i_;  // keep the Jacobian point's stage
    Linear& lin = cur();
    lin.p = Eigen::Map<const VecP>(x);
    SqL& g = lin.G;
    g.setZero();
    VecL h = VecL::Zero();
    constexpr double c = kScaledFieldConstant;
    double wsum = 0.0;
    Eigen::Vector3d bsum = Eigen::Vector3d::Zero();
    if constexpr (N == 1) {
      linear_sums_one(x, &g, &h);
    } else {
    for (int k = 0; k < pb.sensors; ++k) {
      const double w = pb.weight[k];
      if (w == 0.0) continue;
      const double ww = w * w;
      Eigen::Vector3d b = pb.measured.col(k);
      if constexpr (!kFreeBackground) b -= pb.background_fixed;
      const auto base = static_cast<std::size_t>(k * N);
      for (int j = 0; j < N; ++j) {
        Slot& s = slots_[base + static_cast<std::size_t>(j)];
        s.d = pb.sensor_mm.col(k) - Eigen::Vector3d(x + 3 * j);
        s.r2 = s.d.squaredNorm();
        s.i2 = 1.0 / s.r2;
        s.cr3 = c * s.i2 * std::sqrt(s.i2);
        s.c5 = 3.0 * s.cr3 * s.i2;
        const double wc5 = ww * s.c5, wcr3 = ww * s.cr3;
        // G_jj += w^2 M^2 = w^2 cr3^2 (3 d d^T / r^2 + I)
        auto gjj = g.template block<3, 3>(3 * j, 3 * j);
        gjj.noalias() += (wcr3 * s.c5) * (s.d * s.d.transpose());
        gjj.diagonal().array() += wcr3 * s.cr3;
        for (int l = 0; l < j; ++l)
          g.template block<3, 3>(3 * j, 3 * l).noalias() +=
              ww * moment_matrix(s) * moment_matrix(slots_[base + static_cast<std::size_t>(l)]);
        if constexpr (kFreeBackground) {
          auto gbj = g.template block<3, 3>(3 * N, 3 * j);
          gbj.noalias() += (wc5 * s.d) * s.d.transpose();
          gbj.diagonal().array() -= wcr3;
        }
        h.template segment<3>(3 * j) += (wc5 * s.d.dot(b)) * s.d - wcr3 * b;
      }
      wsum += ww;
      bsum += ww * b;
    }
    if constexpr (kFreeBackground) {
      g.template block<3, 3>(3 * N, 3 * N).diagonal().array() += wsum;
      h.template segment<3>(3 * N) = bsum;
    }
    g.template triangularView<Eigen::StrictlyUpper>() = g.transpose();
    }
    lin.chol.compute(g);
    if (lin.chol.info() != Eigen::Success) {
      SqL reg = g;
      reg.diagonal().array() += 1e-12 * std::max(g.diagonal().maxCoeff(), 1e-300);
      lin.chol.compute(reg);
    }
    lin.ok = lin.chol.info() == Eigen::Success;
    eval_valid_ = true;
    if (!lin.ok) {
      lin.theta.setConstant(std::numeric_limits<double>::quiet_NaN());
      lin.cost2 = lin.raw = std::numeric_limits<double>::infinity();
      return;
    }
    lin.theta = lin.chol.solve(h);
    residuals(lin.theta, &lin.cost2, &lin.raw);
    lin.ok = std::isfinite(lin.cost2) && lin.theta.allFinite();
  }

  // e_k = A_k theta - b_k from the slots; weighted and raw sums of squares.
  void residuals(const VecL& theta, double* cost2, double* raw) {
    const Problem& pb = *problem_;
    double total = 0.0, plain = 0.0;
    Eigen::Vector3d bg = pb.background_fixed;
    if constexpr (kFreeBackground) bg = theta.template segment<3>(3 * N);
    for (int k = 0; k < pb.sensors; ++k) {
      const double w = pb.weight[k];
      if (w == 0.0) continue;
      Eigen::Vector3d e = bg - pb.measured.col(k);
      const auto base = static_cast<std::size_t>(k * N);
      for (int j = 0; j < N; ++j) {
        const Slot& s = slots_[base + static_cast<std::size_t>(j)];
        const auto m = theta.template segment<3>(3 * j);
        e += (s.c5 * s.d.dot(m)) * s.d - s.cr3 * m;
      }
      e_[static_cast<std::size_t>(k)] = e;
      const double sq = e.squaredNorm();
      plain += sq;
      total += w * w * sq;
    }
    *cost2 = total;
    *raw = plain;
  }

  // Pass 2: the position blocks of the full J^T J and gradient at moments theta (slots and e_ of pass 1):
  //   D_kj = dB_k/dp_j = -dB/dd = -c5 Q,  Q = d m^T + m d^T + s I - t d d^T,  s = m.d, t = 5 s / r^2
  //   Hpp_ij += w^2 D_ki D_kj,  Hpl_il += w^2 D_ki M_kl (and w^2 D_ki for B0),  g_i += w^2 D_ki e_k.
  // Closed forms for one dipole (Q d = r^2 m - 3 s d):
  //   Q^2 = r^2 m m^T - 2 s (d m^T + m d^T) + (|m|^2 + s t) d d^T + s^2 I
  //   Q M = c5 (Q d) d^T - cr3 Q
  void jacobian_stage(const VecL& theta, SqP* hpp, MatPL* hpl, VecP* grad) const {
    if constexpr (N == 1) {
      jacobian_sums_one(theta, hpp, hpl, grad);
      return;
    }
    const Problem& pb = *problem_;
    hpp->setZero();
    hpl->setZero();
    grad->setZero();
    std::array<Eigen::Matrix3d, static_cast<std::size_t>(N)> q;
    std::array<Eigen::Vector3d, static_cast<std::size_t>(N)> qd;
    for (int k = 0; k < pb.sensors; ++k) {
      const double w = pb.weight[k];
      if (w == 0.0) continue;
      const double ww = w * w;
      const auto base = static_cast<std::size_t>(k * N);
      const Eigen::Vector3d& e = e_[static_cast<std::size_t>(k)];
      for (int i = 0; i < N; ++i) {
        const auto iu = static_cast<std::size_t>(i);
        const Slot& si = slots_[base + iu];
        const Eigen::Vector3d& d = si.d;
        const auto m = theta.template segment<3>(3 * i);
        const double sdm = m.dot(d);
        const double t = 5.0 * sdm * si.i2;
        const double r2 = 1.0 / si.i2;
        Eigen::Matrix3d& qi = q[iu];
        qi.noalias() = d * m.transpose();
        qi += qi.transpose().eval();
        qi.noalias() -= (t * d) * d.transpose();
        qi.diagonal().array() += sdm;
        qd[iu] = r2 * m - (3.0 * sdm) * d;
        const double wc5 = ww * si.c5;
        // D_i D_i = c5^2 Q^2
        {
          auto hii = hpp->template block<3, 3>(3 * i, 3 * i);
          const Eigen::Matrix3d dm = d * m.transpose();
          hii.noalias() += (wc5 * si.c5) * (r2 * (m * m.transpose()) - (2.0 * sdm) * (dm + dm.transpose()) +
                                            (m.squaredNorm() + sdm * t) * (d * d.transpose()));
          hii.diagonal().array() += wc5 * si.c5 * sdm * sdm;
        }
        for (int j = 0; j < i; ++j)
          hpp->template block<3, 3>(3 * j, 3 * i).noalias() +=
              (wc5 * slots_[base + static_cast<std::size_t>(j)].c5) * (q[static_cast<std::size_t>(j)] * qi);
        // D_i M_l = -c5_i (c5_l (Q_i d_l) d_l^T - cr3_l Q_i)
        for (int l = 0; l < N; ++l) {
          const Slot& sl = slots_[base + static_cast<std::size_t>(l)];
          const Eigen::Vector3d qdl = l == i ? Eigen::Vector3d(qd[iu]) : Eigen::Vector3d(qi * sl.d);
          hpl->template block<3, 3>(3 * i, 3 * l).noalias() -= (wc5 * sl.c5) * qdl * sl.d.transpose();
          hpl->template block<3, 3>(3 * i, 3 * l) += (wc5 * sl.cr3) * qi;
        }
        if constexpr (kFreeBackground) hpl->template block<3, 3>(3 * i, 3 * N) -= wc5 * qi;
        grad->template segment<3>(3 * i).noalias() -= wc5 * (qi * e);
      }
    }
    hpp->template triangularView<Eigen::StrictlyLower>() = hpp->transpose();
  }

  // One dipole: with m fixed, the sums over sensors of the closed forms above reduce to scalar, vector
  // and symmetric (f d d^T) accumulators; the blocks are assembled once:
  //   Hpp  = A1 m m^T - (v1 m^T + m v1^T) + S1 + a2 I      (A1 = sum W r^2, v1 = sum 2 W s d, a2 = sum W s^2,
  //                                                         S1 = sum W (|m|^2 + s t) d d^T, W = w^2 c5^2)
  //   Hpm  = -m v2^T + v3 m^T + m v3^T + a3 I + S2         (v2 = sum W r^2 d, v3 = sum w^2 c5 cr3 d,
  //                                                         a3 = sum w^2 c5 cr3 s, S2 = sum (3 W s - w^2 c5 cr3 t) d d^T)
  //   HpB0 = -(v4 m^T + m v4^T) - a4 I + S3                (v4 = sum w^2 c5 d, a4 = sum w^2 c5 s, S3 = sum w^2 c5 t d d^T)
  //   g    = -(gv + gm m)                                  (gv = sum w^2 c5 ((m.e - t d.e) d + s e), gm = sum w^2 c5 d.e)
  void jacobian_sums_one(const VecL& theta, SqP* hpp, MatPL* hpl, VecP* grad) const {
    const Problem& pb = *problem_;
    const Eigen::Vector3d m = theta.template segment<3>(0);
    const double m2 = m.squaredNorm();
    SymSum s1, s2, s3;
    double a1 = 0, a2 = 0, a3 = 0, a4 = 0, gm = 0;
    Eigen::Vector3d v1 = Eigen::Vector3d::Zero(), v2 = v1, v3 = v1, v4 = v1, gv = v1;
    for (int k = 0; k < pb.sensors; ++k) {
      const double w = pb.weight[k];
      if (w == 0.0) continue;
      const double ww = w * w;
      const Slot& sl = slots_[static_cast<std::size_t>(k)];
      const Eigen::Vector3d& d = sl.d;
      const Eigen::Vector3d& e = e_[static_cast<std::size_t>(k)];
      const double dd[6] = {d.x() * d.x(), d.x() * d.y(), d.x() * d.z(), d.y() * d.y(), d.y() * d.z(), d.z() * d.z()};
      const double s = m.dot(d);
      const double t = 5.0 * s * sl.i2;
      const double wc5 = ww * sl.c5;
      const double wq = wc5 * sl.c5;
      const double wx = wc5 * sl.cr3;
      a1 += wq * sl.r2;
      v1 += (2.0 * wq * s) * d;
      s1.add(wq * (m2 + s * t), dd);
      a2 += wq * s * s;
      v2 += (wq * sl.r2) * d;
      v3 += wx * d;
      a3 += wx * s;
      s2.add(3.0 * wq * s - wx * t, dd);
      v4 += wc5 * d;
      a4 += wc5 * s;
      s3.add(wc5 * t, dd);
      const double de = d.dot(e);
      gv += (wc5 * (m.dot(e) - t * de)) * d + (wc5 * s) * e;
      gm += wc5 * de;
    }
    Eigen::Matrix3d hpp3 = (a1 * m) * m.transpose() - v1 * m.transpose() - m * v1.transpose() + s1.matrix();
    hpp3.diagonal().array() += a2;
    *hpp = hpp3;
    Eigen::Matrix3d hpm = -m * v2.transpose() + v3 * m.transpose() + m * v3.transpose() + s2.matrix();
    hpm.diagonal().array() += a3;
    hpl->template block<3, 3>(0, 0) = hpm;
    if constexpr (kFreeBackground) {
      Eigen::Matrix3d hpb = s3.matrix() - v4 * m.transpose() - m * v4.transpose();
      hpb.diagonal().array() -= a4;
      hpl->template block<3, 3>(0, 3) = hpb;
    }
    grad->template segment<3>(0) = -(gv + gm * m);
  }

  const Problem* problem_;
  std::vector<Slot> slots_;          // per sensor and dipole, sensor-major
  std::vector<Eigen::Vector3d> e_;   // residuals (uT) of the last linear stage
  // The last evaluation and the last one with a Jacobian: two buffers, swapped rather than copied.
  std::array<Linear, 2> lin_;
  int cur_i_ = 0, jac_i_ = 1;
  Linear& cur() { return lin_[static_cast<std::size_t>(cur_i_)]; }
  Linear& jac() { return lin_[static_cast<std::size_t>(jac_i_)]; }
  bool eval_valid_ = false, jac_valid_ = false;
  SqP jac_hpp_ = SqP::Zero();
  MatPL jac_hpl_ = MatPL::Zero();
  VecP grad_ = VecP::Zero();
  SmallCholesky<NP> llt_;
  Cost cost_;
  Tiny tiny_;
  typename Tiny::Parameters params_ = Tiny::Parameters::Zero();
};

template <int N>
std::unique_ptr<SolverBase> make_varpro(const Problem* p, const DipoleFitOptions& o) {
  if (p->background_model == BackgroundModel::kFree) return std::make_unique<VarProSolver<N, true>>(p, o);
  return std::make_unique<VarProSolver<N, false>>(p, o);
}

template <int NP>
std::unique_ptr<SolverBase> make_fixed(const Problem* p, const DipoleFitOptions& o) {
  return std::make_unique<Solver<NP>>(p, o);
}

std::unique_ptr<SolverBase> make_solver(const Problem* p, const DipoleFitOptions& o) {
  // Free moments, free or fixed background, plain least squares: variable projection, all fixed-size.
  if (!p->moment_on_sphere && p->background_model != BackgroundModel::kKnownMagnitude && p->loss == RobustLoss::kNone) {
    switch (p->num_dipoles) {
      case 1: return make_varpro<1>(p, o);
      case 2: return make_varpro<2>(p, o);
      case 3: return make_varpro<3>(p, o);
      default: return make_varpro<4>(p, o);
    }
  }
  switch (p->num_parameters) {
    // Fixed sizes for the paper's fits (9, and its reduced 8 and 7) and two free magnets (15); the rest
    // run on the dynamic-size solver, which allocates nothing per fit either after its first one.
    case 7: return make_fixed<7>(p, o);
    case 8: return make_fixed<8>(p, o);
    case 9: return make_fixed<9>(p, o);
    case 15: return make_fixed<15>(p, o);
    default: return std::make_unique<Solver<Eigen::Dynamic>>(p, o);
  }
}

bool all_finite(const Eigen::Vector3d& v) { return v.allFinite(); }

}  // namespace

const char* to_string(FitTermination t) {
  switch (t) {
    case FitTermination::kConverged: return "converged";
    case FitTermination::kHitIterationLimit: return "hit iteration limit";
    case FitTermination::kDiverged: return "diverged";
    case FitTermination::kNonFiniteInput: return "non-finite input";
    case FitTermination::kInvalidInput: return "invalid input";
  }
  return "unknown";
}

int DipoleFitOptions::num_parameters() const {
  const int per_dipole = moment_model == MomentModel::kFree ? 6 : 5;
  const int bg = background_model == BackgroundModel::kFree ? 3
                 : background_model == BackgroundModel::kKnownMagnitude ? 2
                                                                        : 0;
  return num_dipoles * per_dipole + bg;
}

bool DipoleFitOptions::IsValid(std::size_t sensors, std::string* error) const {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  if (num_dipoles < 1 || num_dipoles > kMaxDipoles)
    return fail(fmt::format("num_dipoles = {}: must be 1..{}", num_dipoles, kMaxDipoles));
  if (moment_model == MomentModel::kKnownMagnitude && !(moment_magnitude > 0 && std::isfinite(moment_magnitude)))
    return fail("moment_magnitude must be a positive finite number (A m^2) with MomentModel::kKnownMagnitude");
  if (background_model == BackgroundModel::kKnownMagnitude &&
      !(background_magnitude > 0 && std::isfinite(background_magnitude)))
    return fail("background_magnitude must be a positive finite number (T) with BackgroundModel::kKnownMagnitude");
  if (background_model == BackgroundModel::kFixed && !background_vector.allFinite())
    return fail("background_vector must be finite with BackgroundModel::kFixed");
  if (!(noise_sigma > 0 && std::isfinite(noise_sigma))) return fail("noise_sigma must be positive (T)");
  if (!sensor_noise_sigma.empty() && sensor_noise_sigma.size() != sensors)
    return fail(fmt::format("sensor_noise_sigma has {} entries for {} sensors", sensor_noise_sigma.size(), sensors));
  for (double s : sensor_noise_sigma)
    if (!(s > 0 && std::isfinite(s))) return fail("sensor_noise_sigma entries must be positive (T)");
  if (!sensor_weight.empty() && sensor_weight.size() != sensors)
    return fail(fmt::format("sensor_weight has {} entries for {} sensors", sensor_weight.size(), sensors));
  for (double w : sensor_weight)
    if (!(w >= 0 && std::isfinite(w))) return fail("sensor_weight entries must be finite and >= 0");
  if (loss != RobustLoss::kNone && !(loss_scale > 0 && std::isfinite(loss_scale)))
    return fail("loss_scale must be positive (in units of sigma)");
  if (max_iterations < 1) return fail("max_iterations must be >= 1");
  if (!(function_tolerance >= 0) || !(parameter_tolerance >= 0) || !(gradient_tolerance >= 0))
    return fail("tolerances must be >= 0");
  if (!(min_sensor_distance >= 0) || !(max_distance > min_sensor_distance))
    return fail("need 0 <= min_sensor_distance < max_distance");
  if (3 * static_cast<int>(sensors) < num_parameters())
    return fail(fmt::format("{} sensors give {} field components, fewer than the {} parameters", sensors,
                            3 * sensors, num_parameters()));
  return true;
}

DipoleState DipoleFitResult::state() const {
  DipoleState s;
  s.num_dipoles = num_dipoles;
  for (int j = 0; j < num_dipoles; ++j) {
    const auto ju = static_cast<std::size_t>(j);
    s.dipoles[ju].position = dipoles[ju].position;
    s.dipoles[ju].moment = dipoles[ju].moment;
  }
  s.background = background;
  return s;
}

std::string DipoleFitResult::summary() const {
  std::string out = fmt::format("DipoleFit {} after {} iterations: {} residuals, {} parameters, chi2/dof = {:.3f}, "
                                "residual RMS = {:.4g} uT.",
                                to_string(termination), iterations, num_residuals, num_parameters, chi2_per_dof,
                                residual_rms * 1e6);
  for (int j = 0; j < num_dipoles; ++j) {
    const auto& d = dipoles[static_cast<std::size_t>(j)];
    out += fmt::format(
        " Dipole {}: position ({:.3f}, {:.3f}, {:.3f}) mm +- ({:.3f}, {:.3f}, {:.3f}) mm, |m| = {:.5g} +- {:.2g} A m^2, "
        "direction polar {:.2f} deg azimuth {:.2f} deg.",
        j, d.position.x() * 1e3, d.position.y() * 1e3, d.position.z() * 1e3, d.sigma_position.x() * 1e3,
        d.sigma_position.y() * 1e3, d.sigma_position.z() * 1e3, d.moment_magnitude, d.sigma_moment_magnitude,
        d.polar * 180.0 / M_PI, d.azimuth * 180.0 / M_PI);
  }
  out += fmt::format(" B0 = ({:.3f}, {:.3f}, {:.3f}) uT, |B0| = {:.3f} uT.", background.x() * 1e6,
                     background.y() * 1e6, background.z() * 1e6, background.norm() * 1e6);
  return out;
}

struct DipoleFit::Impl {
  SensorArray array;
  DipoleFitOptions options;
  Problem problem;
  std::unique_ptr<SolverBase> solver;
  Information info;  // chi-square and inverse information at the last solution

  Impl(SensorArray a, DipoleFitOptions o) : array(std::move(a)), options(std::move(o)) {
    array.validate();
    std::string why;
    if (!options.IsValid(array.size(), &why)) throw Error("DipoleFitOptions: " + why);
    Problem& p = problem;
    p.num_dipoles = options.num_dipoles;
    p.moment_on_sphere = options.moment_model == MomentModel::kKnownMagnitude;
    p.background_model = options.background_model;
    p.dipole_stride = p.moment_on_sphere ? 5 : 6;
    p.background_offset = p.num_dipoles * p.dipole_stride;
    p.num_parameters = options.num_parameters();
    p.sensors = static_cast<int>(array.size());
    p.sensor_mm.resize(3, p.sensors);
    p.measured.resize(3, p.sensors);
    p.base_weight.resize(p.sensors);
    for (int k = 0; k < p.sensors; ++k) {
      const auto& s = array.sensors[static_cast<std::size_t>(k)];
      p.sensor_mm.col(k) = s.position * kLengthScale;
      const double sigma = options.sensor_noise_sigma.empty() ? options.noise_sigma
                                                              : options.sensor_noise_sigma[static_cast<std::size_t>(k)];
      const double wt = options.sensor_weight.empty() ? 1.0 : options.sensor_weight[static_cast<std::size_t>(k)];
      const bool excluded = std::find(options.excluded_sensor_ids.begin(), options.excluded_sensor_ids.end(), s.id) !=
                            options.excluded_sensor_ids.end();
      p.base_weight[k] = excluded ? 0.0 : std::sqrt(wt) / (sigma * kFieldScale);
    }
    p.weight = p.base_weight;
    p.moment_radius = options.moment_magnitude * kMomentScale;
    p.background_radius = options.background_magnitude * kFieldScale;
    p.background_fixed = options.background_vector * kFieldScale;
    p.loss = options.loss;
    p.loss_scale2 = options.loss_scale * options.loss_scale;
    solver = make_solver(&problem, options);
  }

  bool fit(const FieldFrame& frame, const DipoleState& initial, DipoleFitResult* out);
  void fill_covariance(const double* x, const MaxMat& inverse, DipoleFitResult* out) const;
  // Sets the per-frame weights (0 for invalid/excluded sensors); returns the number of active sensors.
  int set_weights(const std::vector<std::uint8_t>& valid);
  // Centres the sphere charts on `state` and writes its scaled parameter vector.
  void encode(const DipoleState& state, double* x);
  void decode(const double* x, DipoleFitResult* res) const;
  bool cramer_rao_bound(const DipoleState& truth, DipoleFitResult* bound, const std::vector<std::uint8_t>& valid);
};

int DipoleFit::Impl::set_weights(const std::vector<std::uint8_t>& valid) {
  int active = 0;
  for (int k = 0; k < problem.sensors; ++k) {
    const bool use = (valid.empty() || valid[static_cast<std::size_t>(k)] != 0) && problem.base_weight[k] > 0;
    problem.weight[k] = use ? problem.base_weight[k] : 0.0;
    active += use ? 1 : 0;
  }
  return active;
}

void DipoleFit::Impl::encode(const DipoleState& state, double* x) {
  Problem& p = problem;
  for (int j = 0; j < p.num_dipoles; ++j) {
    const auto ju = static_cast<std::size_t>(j);
    const auto& d = state.dipoles[ju];
    double* xd = x + j * p.dipole_stride;
    for (int i = 0; i < 3; ++i) xd[i] = d.position[i] * kLengthScale;
    if (p.moment_on_sphere) {
      p.moment_basis[ju] = tangent_basis(d.moment);
      xd[3] = xd[4] = 0.0;
    } else {
      for (int i = 0; i < 3; ++i) xd[3 + i] = d.moment[i] * kMomentScale;
    }
  }
  double* xb = x + p.background_offset;
  if (p.background_model == BackgroundModel::kFree) {
    for (int i = 0; i < 3; ++i) xb[i] = state.background[i] * kFieldScale;
  } else if (p.background_model == BackgroundModel::kKnownMagnitude) {
    p.background_basis = tangent_basis(state.background);
    xb[0] = xb[1] = 0.0;
  }
}

void DipoleFit::Impl::decode(const double* x, DipoleFitResult* out) const {
  const Problem& p = problem;
  for (int j = 0; j < p.num_dipoles; ++j) {
    auto& e = out->dipoles[static_cast<std::size_t>(j)];
    Eigen::Vector3d m = Eigen::Vector3d::Zero();
    p.decode_moment(x, j, &m, nullptr);
    e.position = Eigen::Vector3d(x + j * p.dipole_stride) / kLengthScale;
    e.moment = m / kMomentScale;
    e.moment_magnitude = e.moment.norm();
    e.direction = e.moment_magnitude > 0 ? Eigen::Vector3d(e.moment / e.moment_magnitude) : Eigen::Vector3d::UnitZ();
    e.polar = std::acos(std::clamp(e.direction.z(), -1.0, 1.0));
    e.azimuth = std::atan2(e.direction.y(), e.direction.x());
  }
  Eigen::Vector3d bg = Eigen::Vector3d::Zero();
  p.decode_background(x, &bg, nullptr);
  out->background = bg / kFieldScale;
}

bool DipoleFit::Impl::cramer_rao_bound(const DipoleState& truth, DipoleFitResult* bound,
                                       const std::vector<std::uint8_t>& valid) {
  DipoleFitResult& res = *bound;
  res = DipoleFitResult{};
  res.num_dipoles = problem.num_dipoles;
  res.num_parameters = problem.num_parameters;
  if (truth.num_dipoles != problem.num_dipoles || (!valid.empty() && valid.size() != array.size())) return false;
  const int active = set_weights(valid);
  res.num_residuals = 3 * active;
  res.dof = res.num_residuals - res.num_parameters;
  if (res.num_residuals < res.num_parameters) return false;
  std::array<double, kMaxFitParameters> x{};
  encode(truth, x.data());
  decode(x.data(), &res);
  problem.robust = false;
  // Residuals are irrelevant to the bound; the Jacobian at the truth is all it needs.
  problem.measured.setZero();
  solver->information(x.data(), false, true, &info);
  if (info.invertible) fill_covariance(x.data(), info.inverse, &res);
  res.termination = FitTermination::kConverged;
  return res.covariance.size() > 0;
}

// Maps the inverse information of the scaled parameters at x to the covariance of the SI 3-vector
// parameters (per dipole position and moment, then B0) and fills the sigmas of *out.
void DipoleFit::Impl::fill_covariance(const double* x, const MaxMat& inverse, DipoleFitResult* out) const {
  DipoleFitResult& res = *out;
  const Problem& p = problem;
  const int np = p.num_parameters;
  const int nsi = 6 * p.num_dipoles + 3;
  res.covariance.resize(nsi, nsi);
  if (!p.moment_on_sphere && p.background_model == BackgroundModel::kFree) {
    // The scaled and SI parameters differ by a unit factor each: scale rows and columns.
    std::array<double, kMaxFitParameters> unit{};
    for (int j = 0; j < p.num_dipoles; ++j)
      for (int i = 0; i < 3; ++i) {
        unit[static_cast<std::size_t>(6 * j + i)] = 1.0 / kLengthScale;
        unit[static_cast<std::size_t>(6 * j + 3 + i)] = 1.0 / kMomentScale;
      }
    for (int i = 0; i < 3; ++i) unit[static_cast<std::size_t>(6 * p.num_dipoles + i)] = 1.0 / kFieldScale;
    for (int c = 0; c < nsi; ++c)
      for (int r = 0; r < nsi; ++r)
        res.covariance(r, c) = inverse(r, c) * unit[static_cast<std::size_t>(r)] * unit[static_cast<std::size_t>(c)];
  } else {
    // Charts (known |m| or |B0|): propagate through the Jacobian of the SI parameters.
    std::array<Mat32, kMaxDipoles> dmom;
    for (int j = 0; j < p.num_dipoles; ++j) {
      Eigen::Vector3d m = Eigen::Vector3d::Zero();
      dmom[static_cast<std::size_t>(j)].setZero();
      p.decode_moment(x, j, &m, &dmom[static_cast<std::size_t>(j)]);
    }
    Eigen::Vector3d bgv = Eigen::Vector3d::Zero();
    Mat32 dbg = Mat32::Zero();
    p.decode_background(x, &bgv, &dbg);
    MaxMat t = MaxMat::Zero(nsi, np);
    for (int j = 0; j < p.num_dipoles; ++j) {
      const int o = j * p.dipole_stride;
      t.block(6 * j, o, 3, 3) = Eigen::Matrix3d::Identity() / kLengthScale;
      if (p.moment_on_sphere) {
        t.block(6 * j + 3, o + 3, 3, 2) = dmom[static_cast<std::size_t>(j)] / kMomentScale;
      } else {
        t.block(6 * j + 3, o + 3, 3, 3) = Eigen::Matrix3d::Identity() / kMomentScale;
      }
    }
    const int bo = 6 * p.num_dipoles;
    if (p.background_model == BackgroundModel::kFree) {
      t.block(bo, p.background_offset, 3, 3) = Eigen::Matrix3d::Identity() / kFieldScale;
    } else if (p.background_model == BackgroundModel::kKnownMagnitude) {
      t.block(bo, p.background_offset, 3, 2) = dbg / kFieldScale;
    }
    const MaxMat ti = t * inverse;
    res.covariance.noalias() = ti * t.transpose();
  }
  for (int j = 0; j < p.num_dipoles; ++j) {
    auto& e = res.dipoles[static_cast<std::size_t>(j)];
    const Eigen::Matrix3d cp = res.covariance.block(6 * j, 6 * j, 3, 3);
    const Eigen::Matrix3d cm = res.covariance.block(6 * j + 3, 6 * j + 3, 3, 3);
    e.sigma_position = cp.diagonal().cwiseMax(0.0).cwiseSqrt();
    e.sigma_moment = cm.diagonal().cwiseMax(0.0).cwiseSqrt();
    e.sigma_moment_magnitude = std::sqrt(std::max(0.0, e.direction.dot(cm * e.direction)));
  }
  const int bo = 6 * p.num_dipoles;
  const Eigen::Matrix3d cb = res.covariance.block(bo, bo, 3, 3);
  res.sigma_background = cb.diagonal().cwiseMax(0.0).cwiseSqrt();
  const double bn = res.background.norm();
  if (bn > 0) {
    const Eigen::Vector3d ub = res.background / bn;
    res.sigma_background_magnitude = std::sqrt(std::max(0.0, ub.dot(cb * ub)));
  }
}

bool DipoleFit::Impl::fit(const FieldFrame& frame, const DipoleState& initial, DipoleFitResult* out) {
  DipoleFitResult& res = *out;
  Problem& p = problem;
  res.num_dipoles = p.num_dipoles;
  res.num_parameters = p.num_parameters;
  res.iterations = 0;
  res.covariance.resize(0, 0);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  for (auto& e : res.dipoles) {
    e.sigma_position.setConstant(nan);
    e.sigma_moment.setConstant(nan);
    e.sigma_moment_magnitude = nan;
  }
  res.sigma_background.setConstant(nan);
  res.sigma_background_magnitude = nan;
  auto finish = [&](FitTermination t) {
    res.termination = t;
    return t == FitTermination::kConverged;
  };

  if (frame.size() != static_cast<std::size_t>(p.sensors) || frame.field.cols() != p.sensors ||
      initial.num_dipoles != p.num_dipoles)
    return finish(FitTermination::kInvalidInput);

  const int active = set_weights(frame.valid);
  bool finite = true;
  for (int k = 0; k < p.sensors; ++k) {
    if (p.weight[k] == 0.0) continue;
    finite = finite && frame.field.col(k).allFinite();
    p.measured.col(k) = frame.field.col(k) * kFieldScale;
  }
  for (int j = 0; j < p.num_dipoles; ++j) {
    const auto& d = initial.dipoles[static_cast<std::size_t>(j)];
    finite = finite && all_finite(d.position) && all_finite(d.moment);
  }
  finite = finite && all_finite(initial.background);
  if (!finite) return finish(FitTermination::kNonFiniteInput);
  res.num_residuals = 3 * active;
  res.dof = res.num_residuals - p.num_parameters;
  if (res.num_residuals < p.num_parameters) return finish(FitTermination::kInvalidInput);

  // Starting point in scaled units; the sphere charts are centred on the starting directions.
  std::array<double, kMaxFitParameters> x{};
  encode(initial, x.data());
  p.robust = true;
  const Summary s = solver->solve(x.data());
  res.iterations = s.iterations;
  res.initial_chi2 = 2.0 * s.initial_cost;
  decode(x.data(), &res);

  bool valid_region = all_finite(res.background);
  for (int j = 0; j < p.num_dipoles; ++j) {
    const auto& e = res.dipoles[static_cast<std::size_t>(j)];
    if (!all_finite(e.position) || !all_finite(e.moment) || e.position.norm() > options.max_distance) {
      valid_region = false;
      continue;
    }
    const double min_d2 = options.min_sensor_distance * options.min_sensor_distance;
    for (const auto& sensor : array.sensors)
      if ((sensor.position - e.position).squaredNorm() < min_d2) valid_region = false;
  }
  if (!valid_region) return finish(FitTermination::kDiverged);

  // Plain (non-robust) residuals and Jacobian at the solution: chi-square and covariance.
  p.robust = false;
  solver->information(x.data(), options.loss == RobustLoss::kNone, options.compute_covariance, &info);
  res.chi2 = info.chi2;
  const double sum_sq = info.sum_sq;
  res.residual_rms = std::sqrt(sum_sq / std::max(1, res.num_residuals)) / kFieldScale;
  res.chi2_per_dof = res.dof > 0 ? res.chi2 / res.dof : nan;
  if (!std::isfinite(res.chi2)) return finish(FitTermination::kDiverged);

  if (info.invertible) fill_covariance(x.data(), info.inverse, &res);
  return finish(s.hit_limit ? FitTermination::kHitIterationLimit : FitTermination::kConverged);
}

DipoleFit::DipoleFit(SensorArray array, DipoleFitOptions options)
    : impl_(std::make_unique<Impl>(std::move(array), std::move(options))) {}
DipoleFit::~DipoleFit() = default;
DipoleFit::DipoleFit(DipoleFit&&) noexcept = default;
DipoleFit& DipoleFit::operator=(DipoleFit&&) noexcept = default;

bool DipoleFit::fit(const FieldFrame& frame, const DipoleState& initial, DipoleFitResult* result) {
  return impl_->fit(frame, initial, result);
}
bool DipoleFit::cramer_rao_bound(const DipoleState& truth, DipoleFitResult* bound,
                                 const std::vector<std::uint8_t>& valid) {
  return impl_->cramer_rao_bound(truth, bound, valid);
}

void DipoleFit::predict(const DipoleState& state, FieldFrame* frame) const {
  const auto n = array().size();
  if (frame->size() != n || frame->field.cols() != static_cast<Eigen::Index>(n)) frame->resize(n);
  for (std::size_t k = 0; k < n; ++k) {
    Eigen::Vector3d b = state.background;
    for (int j = 0; j < state.num_dipoles; ++j)
      b += dipole_field(array().sensors[k].position, state.dipoles[static_cast<std::size_t>(j)]);
    frame->field.col(static_cast<Eigen::Index>(k)) = b;
  }
}

const SensorArray& DipoleFit::array() const { return impl_->array; }
const DipoleFitOptions& DipoleFit::options() const { return impl_->options; }

}  // namespace magtrack
