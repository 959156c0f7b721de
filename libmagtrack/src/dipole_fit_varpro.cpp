// DipoleFit's variable-projection solver: free moments, free or fixed background, plain least squares.
#include <ceres/tiny_solver.h>

#include <limits>
#include <vector>

#include "dipole_fit_internal.hpp"

namespace magtrack::fit_detail {
namespace {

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
    configure_tiny_solver(o, &tiny_);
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
    return summary_of<Tiny>(s);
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
