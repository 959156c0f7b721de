// DipoleFit's variable-projection solver for N = 2..4 free dipoles, free or fixed background, plain
// least squares.
//
// Method (Golub and Pereyra 1973, with Kaufman's 1975 Jacobian): for given magnet positions p the model
// is B_k = sum_j M_kj(p) m_j + B0, linear in theta = (m_1..m_N, B0), so theta*(p) is a small weighted
// linear least-squares solve (its normal matrix G = sum_k w_k^2 A_k^T A_k, A_k = [M_k1 .. M_kN I]) and
// Levenberg-Marquardt (levenberg_marquardt: TinySolver's method on the reduced normal equations) runs on
// the 3N positions alone. Kaufman's reduced Gauss-Newton matrix is the Schur complement of the full J^T J in theta and the
// reduced gradient is the exact gradient of the projected cost, so the minimiser is that of the full
// problem (same estimator, same precision) while the moments and background are optimal at every step.
// The full covariance is the inverse of the full J^T J at the end, by blocks, reusing the last Jacobian
// evaluation's factor of the reduced matrix.
//
// Speed (the several-magnet warm fit of issue 16): the style of dipole_fit_single.cpp carried to N
// dipoles. The frame's active sensors are gathered once per fit into contiguous per-coordinate arrays,
// the per-dipole geometry (d = sensor - magnet, 1/r^2, c/r^3, 3c/r^5) is kept in such arrays too, and
// every sum over sensors the fit needs is a scalar reduction over them that the compiler vectorises
// (`omp simd`; AVX2 + FMA clones where the CPU has them):
//   - per dipole, the diagonal blocks of G and of the Jacobian products, in the closed forms of
//     dipole_fit_single.cpp (products of M = c5 d d^T - cr3 I and Q reduce to a few scalar, vector and
//     symmetric accumulators);
//   - per pair of dipoles, the off-diagonal blocks M_i M_j, Q_i Q_j and Q_i M_j, as products of the
//     per-sensor M and c5 Q entries each dipole's own pass stored.
// The small dense algebra (G's Cholesky, the Schur complement, TinySolver's step) runs on fixed-size
// matrices, the Schur complement and the covariance in column operations (axpy) that vectorise as
// written and cost little to compile (as Eigen expressions they were most of this file's compile time). No allocation per fit. Limits: point dipoles only (finite magnets run the full-parameter LM,
// dipole_fit_lm.cpp); the covariance is the information at the last Jacobian evaluation (as in the other
// solvers), one small step before the reported minimum when the last step was accepted.
// First: dipole_fit_internal.hpp sets Eigen's GEMM threshold, which must precede every Eigen include
// (ceres' too), so that the 9x6 to 15x12 products here stay coefficient-based instead of going through
// the blocked GEMM.
#include "dipole_fit_sums.hpp"

#include <limits>
#include <vector>

namespace magtrack::fit_detail {
namespace {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

// Column operations for the small dense algebra below, on column-major fixed-size storage: every step is
// an update of a whole column, y += a x, which the compiler vectorises as it stands (a dot product
// would need reassociation), with the length a compile-time constant.
template <int R>
[[gnu::always_inline]] inline void axpy(double a, const double* x, double* y) {
  for (int i = 0; i < R; ++i) y[i] += a * x[i];
}
template <int R>
[[gnu::always_inline]] inline void scale_column(double a, double* y) {
  for (int i = 0; i < R; ++i) y[i] *= a;
}
template <int R>
[[gnu::always_inline]] inline void copy_column(const double* x, double* y) {
  for (int i = 0; i < R; ++i) y[i] = x[i];
}

// A^-1 = L^-T L^-1 from A's factor, by columns: Y = L^-1 row by row (Y(i, :) = (e_i - sum_k<i L(i, k)
// Y(k, :)) / L(i, i), held as the columns of y^T), then A^-1(:, b) = sum_i>=b Y(i, b) Y(i, :)^T.
template <int R>
[[gnu::always_inline]] inline void spd_inverse(const SmallCholesky<R>& f, Eigen::Matrix<double, R, R>* out) {
  Eigen::Matrix<double, R, R> yt;  // column i: row i of L^-1
  const auto& l = f.lower();
  double* y = yt.data();
  for (int i = 0; i < R; ++i) {
    double* yi = y + i * R;
    for (int k = 0; k < R; ++k) yi[k] = 0.0;
    yi[i] = 1.0;
    for (int k = 0; k < i; ++k) axpy<R>(-l(i, k), y + k * R, yi);
    scale_column<R>(f.inverse_pivot(i), yi);
  }
  double* o = out->data();
  for (int b = 0; b < R; ++b) {
    double* ob = o + b * R;
    for (int k = 0; k < R; ++k) ob[k] = 0.0;
    for (int i = b; i < R; ++i) axpy<R>(yt(b, i), y + i * R, ob);
  }
}

// The frame's active sensors (positions mm, readings uT, squared weights) in contiguous arrays.
using Sensors = ActiveSensors;

// One dipole's geometry at every active sensor: d = sensor - magnet (mm), 1/r^2, cr3 = c/r^3, c5 = 3c/r^5;
// the field per unit moment M = c5 d d^T - cr3 I (m: xx xy xz yy yz zz) from the linear stage, and
// c5 Q (q: same order; -dB/dp = c5 Q at the stage's moment) from the Jacobian stage, for the pair sums.
struct Geometry : DipoleGeometryArrays {
  std::array<double*, 6> m, q;
  static constexpr std::size_t kArrays = 18;
};

// Geometry of the dipole at (px, py, pz) into g, its field per unit moment M (g.m) and its diagonal
// linear-stage sums (fit_detail::linear_sums): G_jj = S_mm + tmm I, G_Bj = S_mb - tmb I, h_j = sum w^2 M b.
MAGTRACK_SENSOR_LOOP void dipole_linear_sums(const Sensors& a, const Geometry& g, double px, double py, double pz,
                                                   double* out) {
  const SensorInputs in = a.inputs();
  double *m0 = g.m[0], *m1 = g.m[1], *m2 = g.m[2], *m3 = g.m[3], *m4 = g.m[4], *m5 = g.m[5];
  linear_sums(in, g, px, py, pz, out,
              [=](int i, double cr3, double c5, double xx, double xy, double xz, double yy, double yz, double zz) {
                m0[i] = c5 * xx - cr3;
                m1[i] = c5 * xy;
                m2[i] = c5 * xz;
                m3[i] = c5 * yy - cr3;
                m4[i] = c5 * yz;
                m5[i] = c5 * zz - cr3;
              });
}

// Row-major 3x3 product of two symmetric 3x3 matrices given as (xx xy xz yy yz zz), accumulated with weight w.
#define MAGTRACK_SYM_PRODUCT_ACCUMULATE(acc, w, a, b)                         \
  do {                                                                        \
    acc##00 += (w) * ((a)[0] * (b)[0] + (a)[1] * (b)[1] + (a)[2] * (b)[2]); \
    acc##01 += (w) * ((a)[0] * (b)[1] + (a)[1] * (b)[3] + (a)[2] * (b)[4]); \
    acc##02 += (w) * ((a)[0] * (b)[2] + (a)[1] * (b)[4] + (a)[2] * (b)[5]); \
    acc##10 += (w) * ((a)[1] * (b)[0] + (a)[3] * (b)[1] + (a)[4] * (b)[2]); \
    acc##11 += (w) * ((a)[1] * (b)[1] + (a)[3] * (b)[3] + (a)[4] * (b)[4]); \
    acc##12 += (w) * ((a)[1] * (b)[2] + (a)[3] * (b)[4] + (a)[4] * (b)[5]); \
    acc##20 += (w) * ((a)[2] * (b)[0] + (a)[4] * (b)[1] + (a)[5] * (b)[2]); \
    acc##21 += (w) * ((a)[2] * (b)[1] + (a)[4] * (b)[3] + (a)[5] * (b)[4]); \
    acc##22 += (w) * ((a)[2] * (b)[2] + (a)[4] * (b)[4] + (a)[5] * (b)[5]); \
  } while (false)

// sum w^2 M_j M_l (row-major 3x3) from the two dipoles' M arrays.
MAGTRACK_SENSOR_LOOP void pair_linear_sums(const Sensors& a, const Geometry& gj, const Geometry& gl,
                                                 double* out) {
  double s00 = 0, s01 = 0, s02 = 0, s10 = 0, s11 = 0, s12 = 0, s20 = 0, s21 = 0, s22 = 0;
  const int n = a.n;
  const double* ww = a.ww.data();
  const double *j0 = gj.m[0], *j1 = gj.m[1], *j2 = gj.m[2], *j3 = gj.m[3], *j4 = gj.m[4], *j5 = gj.m[5];
  const double *l0 = gl.m[0], *l1 = gl.m[1], *l2 = gl.m[2], *l3 = gl.m[3], *l4 = gl.m[4], *l5 = gl.m[5];
#pragma omp simd reduction(+ : s00, s01, s02, s10, s11, s12, s20, s21, s22)
  for (int i = 0; i < n; ++i) {
    const double mj[6] = {j0[i], j1[i], j2[i], j3[i], j4[i], j5[i]};
    const double ml[6] = {l0[i], l1[i], l2[i], l3[i], l4[i], l5[i]};
    MAGTRACK_SYM_PRODUCT_ACCUMULATE(s, ww[i], mj, ml);
  }
  out[0] = s00; out[1] = s01; out[2] = s02; out[3] = s10; out[4] = s11; out[5] = s12; out[6] = s20; out[7] = s21;
  out[8] = s22;
}

// e_k = sum_j M_kj m_j + B0 - b_k into ex/ey/ez; *total = sum w^2 |e|^2, *plain = sum |e|^2.
template <int N>
MAGTRACK_SENSOR_LOOP void multi_residual_sums(const Sensors& a,
                                                    const std::array<Geometry, static_cast<std::size_t>(N)>& g,
                                                    const double* theta, const double* b0, double* ex, double* ey,
                                                    double* ez, double* total_out, double* plain_out) {
  double total = 0.0, plain = 0.0;
  const int n = a.n;
  const double *bx = a.bx.data(), *by = a.by.data(), *bz = a.bz.data(), *ww = a.ww.data();
  const double b0x = b0[0], b0y = b0[1], b0z = b0[2];
#pragma omp simd reduction(+ : total, plain)
  for (int i = 0; i < n; ++i) {
    double x = b0x - bx[i], y = b0y - by[i], z = b0z - bz[i];
    for (int j = 0; j < N; ++j) {
      const Geometry& gj = g[static_cast<std::size_t>(j)];
      const double mx = theta[3 * j], my = theta[3 * j + 1], mz = theta[3 * j + 2];
      const double dx = gj.dx[i], dy = gj.dy[i], dz = gj.dz[i], cr3 = gj.cr3[i];
      const double q = gj.c5[i] * (dx * mx + dy * my + dz * mz);
      x += q * dx - cr3 * mx;
      y += q * dy - cr3 * my;
      z += q * dz - cr3 * mz;
    }
    ex[i] = x;
    ey[i] = y;
    ez[i] = z;
    const double sq = x * x + y * y + z * z;
    plain += sq;
    total += ww[i] * sq;
  }
  *total_out = total;
  *plain_out = plain;
}

// One dipole's diagonal Jacobian-stage sums at its moment m (fit_detail::jacobian_sums, with e the
// residual of all dipoles), and its c5 Q (g.q; -dB/dp = c5 Q) for the pair sums.
MAGTRACK_SENSOR_LOOP void dipole_jacobian_sums(const Sensors& a, const Geometry& g, const double* ea,
                                                     const double* mv, double* out) {
  const int n = a.n;
  const double mx = mv[0], my = mv[1], mz = mv[2];
  double *q0 = g.q[0], *q1 = g.q[1], *q2 = g.q[2], *q3 = g.q[3], *q4 = g.q[4], *q5 = g.q[5];
  jacobian_sums(n, a.ww.data(), g, ea, ea + n, ea + 2 * n, mv, out,
                [=](int i, double c5, double s, double t, double dx, double dy, double dz, double xx, double xy,
                    double xz, double yy, double yz, double zz) {
                  q0[i] = c5 * (2.0 * dx * mx + s - t * xx);
                  q1[i] = c5 * (dx * my + mx * dy - t * xy);
                  q2[i] = c5 * (dx * mz + mx * dz - t * xz);
                  q3[i] = c5 * (2.0 * dy * my + s - t * yy);
                  q4[i] = c5 * (dy * mz + my * dz - t * yz);
                  q5[i] = c5 * (2.0 * dz * mz + s - t * zz);
                });
}

// The off-diagonal Jacobian-stage blocks of dipoles i and j from their c5 Q and M arrays (D = -c5 Q),
// row-major 3x3 each:
//   out[0..8]   = sum w^2 D_i^T D_j = sum w^2 (c5i Q_i)(c5j Q_j)     (Hpp_ij)
//   out[9..17]  = sum w^2 D_i^T M_j = -sum w^2 (c5i Q_i) M_j         (Hpl_ij)
//   out[18..26] = sum w^2 D_j^T M_i = -sum w^2 (c5j Q_j) M_i         (Hpl_ji)
MAGTRACK_SENSOR_LOOP void pair_jacobian_sums(const Sensors& a, const Geometry& gi, const Geometry& gj,
                                                   double* out) {
  double p00 = 0, p01 = 0, p02 = 0, p10 = 0, p11 = 0, p12 = 0, p20 = 0, p21 = 0, p22 = 0;
  double u00 = 0, u01 = 0, u02 = 0, u10 = 0, u11 = 0, u12 = 0, u20 = 0, u21 = 0, u22 = 0;
  double v00 = 0, v01 = 0, v02 = 0, v10 = 0, v11 = 0, v12 = 0, v20 = 0, v21 = 0, v22 = 0;
  const int n = a.n;
  const double* ww = a.ww.data();
  const double *qi0 = gi.q[0], *qi1 = gi.q[1], *qi2 = gi.q[2], *qi3 = gi.q[3], *qi4 = gi.q[4], *qi5 = gi.q[5];
  const double *qj0 = gj.q[0], *qj1 = gj.q[1], *qj2 = gj.q[2], *qj3 = gj.q[3], *qj4 = gj.q[4], *qj5 = gj.q[5];
  const double *mi0 = gi.m[0], *mi1 = gi.m[1], *mi2 = gi.m[2], *mi3 = gi.m[3], *mi4 = gi.m[4], *mi5 = gi.m[5];
  const double *mj0 = gj.m[0], *mj1 = gj.m[1], *mj2 = gj.m[2], *mj3 = gj.m[3], *mj4 = gj.m[4], *mj5 = gj.m[5];
#pragma omp simd reduction(+ : p00, p01, p02, p10, p11, p12, p20, p21, p22, u00, u01, u02, u10, u11, u12, u20, u21, \
                               u22, v00, v01, v02, v10, v11, v12, v20, v21, v22)
  for (int k = 0; k < n; ++k) {
    const double w = ww[k];
    const double qi[6] = {qi0[k], qi1[k], qi2[k], qi3[k], qi4[k], qi5[k]};
    const double qj[6] = {qj0[k], qj1[k], qj2[k], qj3[k], qj4[k], qj5[k]};
    const double mi[6] = {mi0[k], mi1[k], mi2[k], mi3[k], mi4[k], mi5[k]};
    const double mj[6] = {mj0[k], mj1[k], mj2[k], mj3[k], mj4[k], mj5[k]};
    MAGTRACK_SYM_PRODUCT_ACCUMULATE(p, w, qi, qj);
    MAGTRACK_SYM_PRODUCT_ACCUMULATE(u, -w, qi, mj);
    MAGTRACK_SYM_PRODUCT_ACCUMULATE(v, -w, qj, mi);
  }
  out[0] = p00; out[1] = p01; out[2] = p02; out[3] = p10; out[4] = p11; out[5] = p12; out[6] = p20; out[7] = p21;
  out[8] = p22; out[9] = u00; out[10] = u01; out[11] = u02; out[12] = u10; out[13] = u11; out[14] = u12;
  out[15] = u20; out[16] = u21; out[17] = u22; out[18] = v00; out[19] = v01; out[20] = v02; out[21] = v10;
  out[22] = v11; out[23] = v12; out[24] = v20; out[25] = v21; out[26] = v22;
}
#undef MAGTRACK_SYM_PRODUCT_ACCUMULATE

template <int N, bool kFreeBackground>
class VarProSolver final : public SolverBase {
 public:
  static constexpr int NP = 3 * N;                              // nonlinear: positions
  static constexpr int NL = 3 * N + (kFreeBackground ? 3 : 0);  // linear: moments, background
  static constexpr int NF = NP + NL;
  static constexpr int NM = 3 * N;                              // moments
  using VecP = Eigen::Matrix<double, NP, 1>;
  using SqM = Eigen::Matrix<double, NM, NM>;
  using VecM = Eigen::Matrix<double, NM, 1>;
  using MatM3 = Eigen::Matrix<double, NM, 3>;
  using MatPM = Eigen::Matrix<double, NP, NM>;
  using SqP = Eigen::Matrix<double, NP, NP>;
  using VecL = Eigen::Matrix<double, NL, 1>;
  using SqL = Eigen::Matrix<double, NL, NL>;
  using MatPL = Eigen::Matrix<double, NP, NL>;
  using MatLP = Eigen::Matrix<double, NL, NP>;

  // The linear stage at one set of positions: G = [Gmm Gmb; Gmb^T W I] (the background block is W I),
  // the factor of Gred = Gmm - Gmb Gmb^T / W (of Gmm with a fixed background: the background is
  // eliminated in closed form, as in dipole_fit_single.cpp), theta*(p), the cost at (p, theta*).
  struct Linear {
    VecP p = VecP::Zero();
    double gmm_max_diag = 1.0;  // the largest diagonal entry of Gmm (for the covariance's rank test)
    MatM3 gmb = MatM3::Zero();
    SmallCholesky<NM> chol;
    VecL theta = VecL::Zero();
    double cost2 = 0.0, raw = 0.0;
    bool ok = false;
  };

  // levenberg_marquardt's view of the solver: the cost, and the reduced normal equations.
  struct Reduced {
    VarProSolver* solver;
    double cost(const double* x) const { return solver->cost_at(x); }
    bool normal(const double* x, SqP* h, VecP* grad, double* cost2) const { return solver->normal_at(x, h, grad, cost2); }
  };

  VarProSolver(const Problem* problem, const DipoleFitOptions& o) : problem_(problem) {
    const auto k = static_cast<std::size_t>(problem->sensors);
    stride_ = k;
    sensors_.resize(k);
    geometry_store_.assign(Geometry::kArrays * static_cast<std::size_t>(N) * k, 0.0);
    for (int j = 0; j < N; ++j) {
      double* base = geometry_store_.data() + Geometry::kArrays * static_cast<std::size_t>(j) * k;
      Geometry& g = geometry_[static_cast<std::size_t>(j)];
      g.dx = base;
      g.dy = base + k;
      g.dz = base + 2 * k;
      g.i2 = base + 3 * k;
      g.cr3 = base + 4 * k;
      g.c5 = base + 5 * k;
      for (std::size_t c = 0; c < 6; ++c) {
        g.m[c] = base + (6 + c) * k;
        g.q[c] = base + (12 + c) * k;
      }
    }
    e_.assign(3 * k, 0.0);
    for (Linear& l : lin_) l.chol.compute(SqM::Identity());
    settings_ = lm_settings(o);
  }

  Summary solve(double* x) override {
    gather();
    VecP p;
    for (int j = 0; j < N; ++j)
      for (int i = 0; i < 3; ++i) p[3 * j + i] = x[6 * j + i];
    eval_valid_ = false;
    jac_valid_ = false;
    params_ = p;
    Reduced f{this};
    SmallCholesky<NP> damped;
    const Summary s = levenberg_marquardt<NP>(settings_, f, damped, &params_);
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
    return s;
  }

  // Full-problem information at x (layout: per dipole position, moment; then B0). reuse_last: x is what
  // solve() returned; the last Jacobian evaluation stands in for it (see Solver::information).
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
    bool reuse_factor = false;
    if (reuse_last && jac_valid_) {
      reuse_factor = true;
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
      gather();
      linear_stage(p.data());
      residuals(theta, &out->chi2, &out->sum_sq);
      jacobian_stage(theta, &jac_hpp_, &jac_hpl_, &grad_);
      eval_valid_ = false;  // e_ now holds the residuals at theta, not theta*
      jac_valid_ = false;
      lin = &cur();
    }
    out->invertible = false;
    if (want_inverse) full_inverse(*lin, reuse_factor, out);
  }

  // Inverse of the full J^T J = [Hpp Hpl; Hpl^T G] (jac_hpp_, jac_hpl_ and lin's G) by blocks, with
  // S = Hpp - Hpl G^-1 Hpl^T (Kaufman's matrix) and X = G^-1 Hpl^T:
  //   C_pp = S^-1,  C_lp = -X S^-1,  C_ll = G^-1 + X S^-1 X^T,
  // G^-1 and X from the background's closed-form elimination (Gred = Gmm - Gmb Gmb^T / W):
  //   G^-1 = [Gred^-1, -Gred^-1 Gmb / W; ., I / W + Gmb^T Gred^-1 Gmb / W^2],
  //   X_m = Gred^-1 C^T = L^-T Z,  X_b = (Hpb^T - Gmb^T X_m) / W,
  // into the layout (per dipole position, moment; then B0). Singular (an unobservable direction) when a
  // pivot^2 of the elimination falls below 1e-14 of the largest diagonal. reuse_factor: the blocks are the
  // last Jacobian evaluation's, whose Z^T and factor of S (when not regularised) stand.
  MAGTRACK_SENSOR_LOOP void full_inverse(const Linear& lin, bool reuse_factor, Information* out) {
    if (!lin.ok) return;
    [[maybe_unused]] const double iw = 1.0 / wsum_;
    if (!reuse_factor || jac_regularised_) {
      SqP s;
      reduced_matrix(lin, &s);
      llt_.compute(s);
      jac_regularised_ = false;
    }
    const SmallCholesky<NP>& cs = llt_;
    double max_diag = std::max(jac_hpp_.diagonal().maxCoeff(), lin.gmm_max_diag);
    double min_pivot = std::min(cs.min_pivot2(), lin.chol.min_pivot2());
    if constexpr (kFreeBackground) {
      max_diag = std::max(max_diag, wsum_);
      min_pivot = std::min(min_pivot, wsum_);
    }
    if (cs.info() != Eigen::Success || !(max_diag > 0) || min_pivot < 1e-14 * max_diag) return;
    SqP cpp;
    spd_inverse(cs, &cpp);
    // X^T = (G^-1 Hpl^T)^T (NP x NL, a column per linear parameter): X_m = L^-T Z row by row from the
    // last, X_b from it.
    MatPL xt;
    const auto& l = lin.chol.lower();
    for (int b = NM - 1; b >= 0; --b) {
      double* xb = xt.data() + b * NP;
      copy_column<NP>(jac_zt_.data() + b * NP, xb);
      for (int k = b + 1; k < NM; ++k) axpy<NP>(-l(k, b), xt.data() + k * NP, xb);
      scale_column<NP>(lin.chol.inverse_pivot(b), xb);
    }
    SqL gi = SqL::Zero();  // G^-1
    SqM gi_mm;
    spd_inverse(lin.chol, &gi_mm);
    for (int b = 0; b < NM; ++b) copy_column<NM>(gi_mm.data() + b * NM, gi.data() + b * NL);
    if constexpr (kFreeBackground) {
      for (int c = 0; c < 3; ++c) {
        double* xb = xt.data() + (NM + c) * NP;
        copy_column<NP>(jac_hpl_.data() + (NM + c) * NP, xb);
        for (int b = 0; b < NM; ++b) axpy<NP>(-lin.gmb(b, c), xt.data() + b * NP, xb);
        scale_column<NP>(iw, xb);
        double* gb = gi.data() + (NM + c) * NL;  // G^-1_mb = -Gred^-1 Gmb / W
        for (int b = 0; b < NM; ++b) axpy<NM>(-iw * lin.gmb(b, c), gi_mm.data() + b * NM, gb);
        for (int a = 0; a < NM; ++a) gi(NM + c, a) = gb[a];
      }
      for (int c = 0; c < 3; ++c)
        for (int d = 0; d < 3; ++d) {  // G^-1_bb = I / W - Gmb^T G^-1_mb / W
          double v = c == d ? iw : 0.0;
          for (int b = 0; b < NM; ++b) v -= iw * lin.gmb(b, c) * gi(b, NM + d);
          gi(NM + c, NM + d) = v;
        }
    }
    // C_lp = -X S^-1, C_ll = G^-1 + X S^-1 X^T = G^-1 - C_lp X^T, by columns.
    MatLP x = xt.transpose();
    MatLP clp = MatLP::Zero();
    for (int a = 0; a < NP; ++a)
      for (int c = 0; c < NP; ++c) axpy<NL>(-cpp(c, a), x.data() + c * NL, clp.data() + a * NL);
    SqL& cll = gi;  // G^-1 becomes C_ll in place
    for (int d = 0; d < NL; ++d)
      for (int c = 0; c < NP; ++c) axpy<NL>(-x(d, c), clp.data() + c * NL, cll.data() + d * NL);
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

  // The cost2 at positions x (infinite where the linear stage fails).
  double cost_at(const double* x) {
    if (!(eval_valid_ && cur().p == Eigen::Map<const VecP>(x))) linear_stage(x);
    return cur().ok ? cur().cost2 : std::numeric_limits<double>::infinity();
  }

  // Kaufman's reduced matrix, the Schur complement in theta of the full J^T J at the last Jacobian
  // stage's blocks and lin's G:
  //   Hred = Hpp - Hpl G^-1 Hpl^T = Hpp - Hpb Hpb^T / W - Z^T Z,  Z = L^-1 C^T,  C = Hpm - Hpb Gmb^T / W
  // (Gred = L L^T; with a fixed background Hpb is absent and C = Hpm). Leaves Z^T in jac_zt_. In column
  // operations (Eigen's expression templates for these products cost more to compile than the whole
  // solver, and ran slower); an AVX2 clone as the sensor loops.
  MAGTRACK_SENSOR_LOOP void reduced_matrix(const Linear& lin, SqP* hred) {
    const double* hpl = jac_hpl_.data();  // column c: the position rows of J^T J for linear parameter c
    [[maybe_unused]] const double iw = 1.0 / wsum_;
    const auto& l = lin.chol.lower();
    double* zt = jac_zt_.data();
    for (int a = 0; a < NM; ++a) {  // Z(a, :) = (C^T(a, :) - sum_k<a L(a, k) Z(k, :)) / L(a, a)
      double* za = zt + a * NP;
      copy_column<NP>(hpl + a * NP, za);
      if constexpr (kFreeBackground)
        for (int c = 0; c < 3; ++c) axpy<NP>(-iw * lin.gmb(a, c), hpl + (NM + c) * NP, za);
      for (int k = 0; k < a; ++k) axpy<NP>(-l(a, k), zt + k * NP, za);
      scale_column<NP>(lin.chol.inverse_pivot(a), za);
    }
    for (int q = 0; q < NP; ++q) {
      double* hq = hred->data() + q * NP;
      copy_column<NP>(jac_hpp_.data() + q * NP, hq);
      if constexpr (kFreeBackground)
        for (int c = 0; c < 3; ++c) axpy<NP>(-iw * jac_hpl_(q, NM + c), hpl + (NM + c) * NP, hq);
      for (int a = 0; a < NM; ++a) axpy<NP>(-jac_zt_(q, a), zt + a * NP, hq);
    }
  }

  // Kaufman's reduced normal equations at positions x (reduced_matrix); its factor is kept for the
  // covariance. False where they cannot be formed.
  bool normal_at(const double* x, SqP* h, VecP* grad, double* cost2) {
    if (!(eval_valid_ && cur().p == Eigen::Map<const VecP>(x))) linear_stage(x);
    const Linear& lin = cur();
    if (!lin.ok) return false;
    jacobian_stage(lin.theta, &jac_hpp_, &jac_hpl_, &grad_);
    SqP& hred = *h;
    reduced_matrix(lin, &hred);
    llt_.compute(hred);
    jac_regularised_ = llt_.info() != Eigen::Success;
    if (jac_regularised_) {
      const double scale = std::max(hred.diagonal().cwiseAbs().maxCoeff(), 1e-300);
      hred.diagonal().array() += 1e-12 * scale;
      llt_.compute(hred);
    }
    *grad = grad_;
    *cost2 = lin.cost2;
    jac_i_ = cur_i_;
    jac_valid_ = true;
    return llt_.info() == Eigen::Success && std::isfinite(lin.cost2);
  }

 private:
  // The frame's active sensors (weight > 0) into contiguous arrays (a fixed background subtracted).
  void gather() { gather_active_sensors<kFreeBackground>(*problem_, sensors_, &wsum_, &bsum_); }

  // At positions x: the geometry, G's blocks and h = A^T W b, theta*, residuals. Fills cur(). With a free
  // background, for given moments the best B0 is (bsum - Gmb^T m) / W, so the moments solve
  //   Gred m = hm - Gmb bsum / W,  Gred = Gmm - Gmb Gmb^T / W.
  void linear_stage(const double* x) {
    if (cur_i_ == jac_i_) cur_i_ = 1 - jac_i_;  // keep the Jacobian point's stage
    Linear& lin = cur();
    lin.p = Eigen::Map<const VecP>(x);
    SqM gred;  // Gmm, then Gred
    VecM h;
    double q[kLinearSums];
    for (int j = 0; j < N; ++j) {
      dipole_linear_sums(sensors_, geometry_[static_cast<std::size_t>(j)], x[3 * j], x[3 * j + 1], x[3 * j + 2], q);
      const double tmm = q[6], tmb = q[13];
      const double gjj[6] = {q[0] + tmm, q[1], q[2], q[3] + tmm, q[4], q[5] + tmm};
      gred.template block<3, 3>(3 * j, 3 * j) = sym3(gjj);
      if constexpr (kFreeBackground) {
        const double gbj[6] = {q[7] - tmb, q[8], q[9], q[10] - tmb, q[11], q[12] - tmb};
        lin.gmb.template block<3, 3>(3 * j, 0) = sym3(gbj);
      }
      h.template segment<3>(3 * j) = Vec3(q[14], q[15], q[16]);
    }
    double pq[9];
    for (int j = 1; j < N; ++j)
      for (int l = 0; l < j; ++l) {
        pair_linear_sums(sensors_, geometry_[static_cast<std::size_t>(j)], geometry_[static_cast<std::size_t>(l)], pq);
        for (int a = 0; a < 3; ++a)  // sum w^2 M_j M_l (row-major in pq) and its transpose
          for (int b = 0; b < 3; ++b) gred(3 * j + a, 3 * l + b) = gred(3 * l + b, 3 * j + a) = pq[3 * a + b];
      }
    lin.gmm_max_diag = gred.diagonal().maxCoeff();
    [[maybe_unused]] const double iw = 1.0 / wsum_;
    if constexpr (kFreeBackground) {
      const MatM3& gmb = lin.gmb;
      for (int b = 0; b < NM; ++b) {
        for (int a = b; a < NM; ++a) {
          const double v = iw * (gmb(a, 0) * gmb(b, 0) + gmb(a, 1) * gmb(b, 1) + gmb(a, 2) * gmb(b, 2));
          gred(a, b) -= v;
          if (a != b) gred(b, a) -= v;
        }
        h[b] -= iw * (gmb(b, 0) * bsum_[0] + gmb(b, 1) * bsum_[1] + gmb(b, 2) * bsum_[2]);
      }
    }
    lin.chol.compute(gred);
    if (lin.chol.info() != Eigen::Success) {
      gred.diagonal().array() += 1e-12 * std::max(gred.diagonal().maxCoeff(), 1e-300);
      lin.chol.compute(gred);
    }
    lin.ok = lin.chol.info() == Eigen::Success;
    eval_valid_ = true;
    if (!lin.ok) {
      lin.theta.setConstant(std::numeric_limits<double>::quiet_NaN());
      lin.cost2 = lin.raw = std::numeric_limits<double>::infinity();
      return;
    }
    const VecM m = lin.chol.solve(h);
    lin.theta.template head<NM>() = m;
    if constexpr (kFreeBackground) lin.theta.template tail<3>() = iw * (bsum_ - lin.gmb.transpose() * m);
    residuals(lin.theta, &lin.cost2, &lin.raw);
    lin.ok = std::isfinite(lin.cost2) && lin.theta.allFinite();
  }

  // e_k = A_k theta - b_k from the geometry; weighted and raw sums of squares.
  void residuals(const VecL& theta, double* cost2, double* raw) {
    Vec3 bg = Vec3::Zero();  // a fixed background is already out of the readings
    if constexpr (kFreeBackground) bg = theta.template segment<3>(3 * N);
    const auto n = static_cast<std::size_t>(sensors_.n);
    multi_residual_sums<N>(sensors_, geometry_, theta.data(), bg.data(), e_.data(), e_.data() + n, e_.data() + 2 * n,
                           cost2, raw);
  }

  // The position blocks of the full J^T J and gradient at moments theta (geometry and e_ of the last
  // linear stage): per dipole in closed form (dipole_jacobian_sums), per pair written out
  // (pair_jacobian_sums).
  void jacobian_stage(const VecL& theta, SqP* hpp, MatPL* hpl, VecP* grad) {
    double q[kJacobianSums];
    DipoleJacobianBlocks d;
    for (int i = 0; i < N; ++i) {
      const Vec3 m = theta.template segment<3>(3 * i);
      dipole_jacobian_sums(sensors_, geometry_[static_cast<std::size_t>(i)], e_.data(), m.data(), q);
      jacobian_blocks<kFreeBackground>(q, m, &d);
      hpp->template block<3, 3>(3 * i, 3 * i) = d.hpp;
      hpl->template block<3, 3>(3 * i, 3 * i) = d.hpm;
      if constexpr (kFreeBackground) hpl->template block<3, 3>(3 * i, 3 * N) = d.hpb;
      grad->template segment<3>(3 * i) = d.grad;
    }
    double pq[27];
    for (int i = 0; i < N; ++i)
      for (int j = i + 1; j < N; ++j) {
        pair_jacobian_sums(sensors_, geometry_[static_cast<std::size_t>(i)],
                           geometry_[static_cast<std::size_t>(j)], pq);
        for (int a = 0; a < 3; ++a)  // the three row-major blocks
          for (int b = 0; b < 3; ++b) {
            (*hpp)(3 * i + a, 3 * j + b) = (*hpp)(3 * j + b, 3 * i + a) = pq[3 * a + b];
            (*hpl)(3 * i + a, 3 * j + b) = pq[9 + 3 * a + b];
            (*hpl)(3 * j + a, 3 * i + b) = pq[18 + 3 * a + b];
          }
      }
  }

  const Problem* problem_;
  std::size_t stride_ = 0;
  Sensors sensors_;                        // the frame's active sensors
  std::vector<double> geometry_store_;     // per dipole: Geometry's arrays, each `stride_` long
  // Views into geometry_store_ (the last linear and Jacobian stages').
  std::array<Geometry, static_cast<std::size_t>(N)> geometry_{};
  std::vector<double> e_;                  // residuals (uT) of the last linear stage: ex, ey, ez blocks
  double wsum_ = 0.0;
  Vec3 bsum_ = Vec3::Zero();
  // The last evaluation and the last one with a Jacobian: two buffers, swapped rather than copied.
  std::array<Linear, 2> lin_;
  int cur_i_ = 0, jac_i_ = 1;
  Linear& cur() { return lin_[static_cast<std::size_t>(cur_i_)]; }
  Linear& jac() { return lin_[static_cast<std::size_t>(jac_i_)]; }
  bool eval_valid_ = false, jac_valid_ = false;
  SqP jac_hpp_ = SqP::Zero();
  MatPL jac_hpl_ = MatPL::Zero();
  VecP grad_ = VecP::Zero();
  MatPM jac_zt_ = MatPM::Zero();  // Z^T, Z = L^-1 C^T at the last Jacobian evaluation
  SmallCholesky<NP> llt_;         // of its reduced matrix
  bool jac_regularised_ = false;  // llt_ is of the regularised matrix
  LmSettings settings_;
  VecP params_ = VecP::Zero();
};

template <int N>
std::unique_ptr<SolverBase> make_varpro(const Problem* p, const DipoleFitOptions& o) {
  if (p->background_model == BackgroundModel::kFree) return std::make_unique<VarProSolver<N, true>>(p, o);
  return std::make_unique<VarProSolver<N, false>>(p, o);
}

}  // namespace

std::unique_ptr<SolverBase> make_varpro_solver(const Problem* p, const DipoleFitOptions& o) {
  // One dipole has its own solver (dipole_fit_single.cpp); this one serves N = 2..4.
  switch (p->num_dipoles) {
    case 2: return make_varpro<2>(p, o);
    case 3: return make_varpro<3>(p, o);
    default: return make_varpro<4>(p, o);
  }
}

}  // namespace magtrack::fit_detail
