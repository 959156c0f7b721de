// DipoleFit's solver for one free dipole with a free or fixed background and plain least squares: the
// paper's 9-parameter fit (Eq. 5), the case tracking runs 200 to 200,000 times a second.
//
// Same method as dipole_fit_varpro.cpp (variable projection, Golub-Pereyra with Kaufman's Jacobian,
// Levenberg-Marquardt on the magnet position alone), specialised for N = 1:
// - the background is eliminated in closed form: for a given position and moment the best B0 is the
//   weighted mean residual, so the moment solves the 3x3 Schur system
//     (Gmm - Gmb Gmb / W) m = hm - Gmb bsum / W,  B0 = (bsum - Gmb m) / W
//   with Gmm = sum w^2 M^2, Gmb = sum w^2 M, W = sum w^2, hm = sum w^2 M b, bsum = sum w^2 b
//   (M = c5 d d^T - cr3 I is the dipole's field per unit moment, symmetric), and every solve in the fit
//   is 3x3;
// - the sensors of a frame are gathered into contiguous per-coordinate arrays, so the per-sensor loops
//   are plain scalar recurrences the compiler vectorises (reductions declared with `omp simd`);
// - the sums over sensors are closed forms in d, m and a few radial factors (see jacobian_sums),
//   accumulated as scalars; 3x3 solves by cofactors (one division) where no factor is needed;
// - the covariance of all 9 parameters comes from the blocks of the last Jacobian evaluation;
// - Levenberg-Marquardt (levenberg_marquardt, TinySolver's method) runs on the reduced 3x3 normal
//   equations directly, so no factor of them is formed during the iterations; its last step, once the
//   model predicts a chi-square change below the tolerance, is taken as the full Gauss-Newton step in all
//   9 parameters without a new evaluation (one of the four linear stages of a warm fit).
// Limits: as the general solver (a start in a mirror minimum stays there; the tracker's cold start
// searches). The model, estimator and precision are those of the full 9-parameter least squares.
// First: dipole_fit_internal.hpp configures Eigen, which must precede every Eigen include (Ceres' too).
#include "dipole_fit_sums.hpp"

#include <limits>
#include <vector>

namespace magtrack::fit_detail {
namespace {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

// Inverse of a symmetric positive definite 3x3 matrix by cofactors: one division, the rest independent
// products (the Cholesky's three dependent square roots and divisions are its latency). The pivots
// of its LDL^T (leading minors' ratios) are kept for rank tests.
struct SpdInverse3 {
  Mat3 inv = Mat3::Identity();
  double p0 = 1, p1 = 1, p2 = 1;
  bool ok = true;

  bool compute(const Mat3& a) {
    const double a00 = a(0, 0), a10 = a(1, 0), a20 = a(2, 0), a11 = a(1, 1), a21 = a(2, 1), a22 = a(2, 2);
    const double c00 = a11 * a22 - a21 * a21, c10 = a20 * a21 - a10 * a22, c20 = a10 * a21 - a20 * a11;
    const double c11 = a00 * a22 - a20 * a20, c21 = a10 * a20 - a00 * a21, c22 = a00 * a11 - a10 * a10;
    const double det = a00 * c00 + a10 * c10 + a20 * c20;
    ok = a00 > 0.0 && c22 > 0.0 && det > 0.0 && std::isfinite(det);
    if (!ok) return false;
    const double id = 1.0 / det;
    inv << c00 * id, c10 * id, c20 * id, c10 * id, c11 * id, c21 * id, c20 * id, c21 * id, c22 * id;
    p0 = a00;
    p1 = c22 / a00;
    p2 = det / c22;
    return true;
  }
  Vec3 solve(const Vec3& b) const { return inv * b; }
  Eigen::ComputationInfo info() const { return ok ? Eigen::Success : Eigen::NumericalIssue; }
  double min_pivot2() const { return std::min({p0, p1, p2}); }
};

// Factors *a, adding a tiny multiple of its diagonal when it is numerically singular (an unobservable
// direction), so a step can still be taken (*a then holds the matrix factored); false when even that fails.
bool factor_regularised(Mat3* a, SpdInverse3* l) {
  if (l->compute(*a)) return true;
  a->diagonal().array() += 1e-12 * std::max(a->diagonal().cwiseAbs().maxCoeff(), 1e-300);
  return l->compute(*a);
}

// The frame's active sensors in contiguous arrays (positions mm, readings uT, squared weights) and,
// per sensor, the last linear stage's d = sensor - magnet, 1/r^2, cr3 = c/r^3, c5 = 3c/r^5 and residuals.
struct SensorArrays : ActiveSensors {
  std::vector<double> dx, dy, dz, i2, cr3, c5, ex, ey, ez;
  void resize(std::size_t k) {
    ActiveSensors::resize(k);
    for (auto* v : {&dx, &dy, &dz, &i2, &cr3, &c5, &ex, &ey, &ez}) v->assign(k, 0.0);
  }
  DipoleGeometryArrays geometry() { return {dx.data(), dy.data(), dz.data(), i2.data(), cr3.data(), c5.data()}; }
};

// The linear stage's sums at magnet position (px, py, pz) (fit_detail::linear_sums); stores the geometry.
MAGTRACK_SENSOR_LOOP void linear_stage_sums(SensorArrays& a, double px, double py, double pz, double* out) {
  linear_sums(a.inputs(), a.geometry(), px, py, pz, out, [](int, double, double, double, double, double, double, double, double) {});
}

// e_k = M_k m + B0 - b_k into a.ex/ey/ez; *total = sum w^2 |e|^2, *plain = sum |e|^2.
MAGTRACK_SENSOR_LOOP void residual_sums(SensorArrays& a, const double* m, const double* b0, double* total_out,
                                        double* plain_out) {
  const double mx = m[0], my = m[1], mz = m[2], b0x = b0[0], b0y = b0[1], b0z = b0[2];
  double total = 0.0, plain = 0.0;
  const int n = a.n;
  const double *dx = a.dx.data(), *dy = a.dy.data(), *dz = a.dz.data(), *cr3 = a.cr3.data(), *c5 = a.c5.data();
  const double *bx = a.bx.data(), *by = a.by.data(), *bz = a.bz.data(), *ww = a.ww.data();
  double *ex = a.ex.data(), *ey = a.ey.data(), *ez = a.ez.data();
#pragma omp simd reduction(+ : total, plain)
  for (int i = 0; i < n; ++i) {
    const double q = c5[i] * (dx[i] * mx + dy[i] * my + dz[i] * mz);
    const double x = b0x + q * dx[i] - cr3[i] * mx - bx[i];
    const double y = b0y + q * dy[i] - cr3[i] * my - by[i];
    const double z = b0z + q * dz[i] - cr3[i] * mz - bz[i];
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

// The Jacobian stage's sums at moment m (fit_detail::jacobian_sums), from the geometry and residuals of
// the last linear stage.
MAGTRACK_SENSOR_LOOP void jacobian_stage_sums(SensorArrays& a, const double* mv, double* out) {
  jacobian_sums(a.n, a.ww.data(), a.geometry(), a.ex.data(), a.ey.data(), a.ez.data(), mv, out,
                [](int, double, double, double, double, double, double, double, double, double, double, double,
                   double) {});
}

template <bool kFreeBackground>
class SingleDipoleSolver final : public SolverBase {
 public:
  // The linear stage at one position: the moment and background that are best there, and the cost.
  struct Linear {
    Vec3 p = Vec3::Zero();
    Mat3 gmm = Mat3::Identity();  // sum w^2 M^2
    Mat3 gmb = Mat3::Zero();      // sum w^2 M
    SpdInverse3 gred;             // of Gmm - Gmb Gmb / W (of Gmm with a fixed background)
    Vec3 m = Vec3::Zero(), b0 = Vec3::Zero();
    double cost2 = 0.0, raw = 0.0;
    bool ok = false;
  };

  // The position blocks of the full J^T J and the gradient at the last Jacobian evaluation, and the
  // reduced (Kaufman) matrix's factor.
  struct JacobianBlocks {
    Mat3 hpp = Mat3::Zero(), hpm = Mat3::Zero(), hpb = Mat3::Zero();
    Vec3 grad = Vec3::Zero();
    Mat3 xm = Mat3::Zero();  // Gred^-1 C^T, C = Hpm - Hpb Gmb / W
    Mat3 hred = Mat3::Identity();  // Kaufman's reduced matrix (regularised when singular)
    SpdInverse3 hred_inverse;
    bool ok = false;
  };

  // levenberg_marquardt's view of the solver: the cost, and the reduced normal equations.
  struct Reduced {
    SingleDipoleSolver* solver;
    double cost(const double* x) const { return solver->cost_at(x); }
    bool normal(const double* x, Mat3* h, Vec3* grad, double* cost2) const { return solver->normal_at(x, h, grad, cost2); }
  };

  SingleDipoleSolver(const Problem* problem, const DipoleFitOptions& o) : problem_(problem) {
    const auto k = static_cast<std::size_t>(problem->sensors);
    a_.resize(k);
    settings_ = lm_settings(o);
  }

  Summary solve(double* x) override {
    gather();
    eval_valid_ = jac_valid_ = false;
    params_ = Vec3(x[0], x[1], x[2]);
    Reduced f{this};
    SpdInverse3 damped;
    Vec3 last_step;
    const Summary s = levenberg_marquardt<3>(settings_, f, damped, &params_, &last_step);
    const Linear* lin = nullptr;
    if (eval_valid_ && cur().p == params_) {
      lin = &cur();
    } else if (jac_valid_ && jac().p == params_) {
      lin = &jac();
    } else {
      linear_stage(params_);
      lin = &cur();
    }
    Vec3 m = lin->m, b0 = lin->b0;
    stepped_ = false;
    if (!last_step.isZero() && jac_valid_ && lin == &jac() && blocks_.ok) {
      take_last_step(last_step, &m, &b0);
      stepped_decrease_ = s.untaken_decrease;
    }
    for (int i = 0; i < 3; ++i) {
      x[i] = params_[i];
      x[3 + i] = m[i];
      if constexpr (kFreeBackground) x[6 + i] = b0[i];
    }
    return s;
  }

  // The step levenberg_marquardt left untaken (it predicted a chi-square change below the tolerance),
  // taken as the full Gauss-Newton step from jac(): the linear parameters move with the position as
  // (dm, dB0) = -X dp, X = G^-1 Hpl^T (see full_inverse), since the gradient in them is zero there. The
  // solution's chi-square is then the model's (jac()'s less the predicted decrease, an error of third
  // order in the step), its covariance and unweighted residuals jac()'s (information).
  void take_last_step(const Vec3& dp, Vec3* m, Vec3* b0) {
    *m -= blocks_.xm * dp;
    if constexpr (kFreeBackground) {
      const Mat3 xb = (blocks_.hpb.transpose() - jac().gmb * blocks_.xm) / wsum_;
      *b0 -= xb * dp;
    }
    params_ += dp;
    stepped_ = true;
    stepped_to_ = params_;
  }

  // See Solver::information: after solve() the last evaluations stand in for the solution's.
  void information(const double* x, bool reuse_last, bool want_inverse, Information* out) override {
    const Vec3 p(x[0], x[1], x[2]);
    const Linear* lin = nullptr;
    if (reuse_last && jac_valid_) {
      if (jac().p == p || (stepped_ && stepped_to_ == p)) {
        lin = &jac();
      } else if (eval_valid_ && cur().p == p) {
        lin = &cur();
      }
    }
    out->invertible = false;
    if (lin != nullptr) {
      out->chi2 = lin->cost2;
      if (stepped_ && stepped_to_ == p) out->chi2 = std::max(0.0, lin->cost2 - stepped_decrease_);
      out->sum_sq = lin->raw;
      if (want_inverse) full_inverse(jac(), blocks_, out);
      return;
    }
    // At the given moment and background (the truth, for the Cramer-Rao bound), not the best ones.
    gather();
    linear_stage(p);
    Linear& at = cur();
    eval_valid_ = jac_valid_ = false;  // the stage will no longer hold theta*(p)
    if (!at.ok) return;
    at.m = Vec3(x[3], x[4], x[5]);
    at.b0 = kFreeBackground ? Vec3(x[6], x[7], x[8]) : Vec3::Zero();
    residuals(&at);
    out->chi2 = at.cost2;
    out->sum_sq = at.raw;
    if (!at.ok) return;
    JacobianBlocks b;
    jacobian_stage(at, &b);
    if (want_inverse && b.ok) full_inverse(at, b, out);
  }

  // The cost2 at position x (infinite where the linear stage fails).
  double cost_at(const double* x) {
    const Eigen::Map<const Vec3> xv(x);
    if (!(eval_valid_ && cur().p == xv)) linear_stage(xv);
    return cur().ok ? cur().cost2 : std::numeric_limits<double>::infinity();
  }

  // Kaufman's reduced normal equations at position x; false where they cannot be formed.
  bool normal_at(const double* x, Mat3* h, Vec3* grad, double* cost2) {
    const Eigen::Map<const Vec3> xv(x);
    if (!(eval_valid_ && cur().p == xv)) linear_stage(xv);
    const Linear& lin = cur();
    if (!lin.ok) return false;
    jacobian_stage(lin, &blocks_);
    jac_i_ = cur_i_;
    jac_valid_ = true;
    *h = blocks_.hred;
    *grad = blocks_.grad;
    *cost2 = lin.cost2;
    return blocks_.ok && std::isfinite(lin.cost2);
  }

 private:
  // The frame's active sensors (weight > 0) into contiguous arrays (a fixed background subtracted).
  void gather() { gather_active_sensors<kFreeBackground>(*problem_, a_, &wsum_, &bsum_); }

  // At position p: per-sensor geometry, G's blocks, the best moment and background, the residuals.
  void linear_stage(const Vec3& p) {
    if (cur_i_ == jac_i_) cur_i_ = 1 - jac_i_;  // keep the Jacobian point's stage
    Linear& lin = cur();
    lin.p = p;
    eval_valid_ = true;
    double q[kLinearSums];
    linear_stage_sums(a_, p.x(), p.y(), p.z(), q);
    const double tmm = q[6], tmb = q[13];
    const double gmm[6] = {q[0] + tmm, q[1], q[2], q[3] + tmm, q[4], q[5] + tmm};
    lin.gmm = sym3(gmm);
    Vec3 h(q[14], q[15], q[16]);
    Mat3 gred = lin.gmm;
    if constexpr (kFreeBackground) {
      const double gmb[6] = {q[7] - tmb, q[8], q[9], q[10] - tmb, q[11], q[12] - tmb};
      lin.gmb = sym3(gmb);
      const double iw = 1.0 / wsum_;
      gred.noalias() -= iw * (lin.gmb * lin.gmb);
      h.noalias() -= iw * (lin.gmb * bsum_);
    }
    lin.ok = factor_regularised(&gred, &lin.gred);
    if (!lin.ok) {
      lin.m.setConstant(std::numeric_limits<double>::quiet_NaN());
      lin.b0 = lin.m;
      lin.cost2 = lin.raw = std::numeric_limits<double>::infinity();
      return;
    }
    lin.m = lin.gred.solve(h);
    if constexpr (kFreeBackground) {
      lin.b0 = (bsum_ - lin.gmb * lin.m) / wsum_;
    } else {
      lin.b0.setZero();
    }
    residuals(&lin);
  }

  // e_k = M_k m + B0 - b_k (fixed background: already subtracted from b); weighted and raw sums.
  void residuals(Linear* lin) {
    double total = 0.0, plain = 0.0;
    residual_sums(a_, lin->m.data(), lin->b0.data(), &total, &plain);
    lin->cost2 = total;
    lin->raw = plain;
    lin->ok = std::isfinite(total) && lin->m.allFinite() && lin->b0.allFinite();
  }

  // The position blocks at lin (its moment, and the geometry and residuals the last linear stage left),
  // from jacobian_sums' closed forms, then Kaufman's reduced matrix
  //   Hred = Hpp - Hpl G^-1 Hpl^T = Hpp - Hpb Hpb^T / W - C X_m,  X_m = Gred^-1 C^T,  C = Hpm - Hpb Gmb / W.
  void jacobian_stage(const Linear& lin, JacobianBlocks* out) {
    double q[kJacobianSums];
    jacobian_stage_sums(a_, lin.m.data(), q);
    DipoleJacobianBlocks d;
    jacobian_blocks<kFreeBackground>(q, lin.m, &d);
    out->hpp = d.hpp;
    out->hpm = d.hpm;
    if constexpr (kFreeBackground) out->hpb = d.hpb;
    out->grad = d.grad;
    Mat3 hred = out->hpp;
    Mat3 ct = out->hpm.transpose();
    if constexpr (kFreeBackground) {
      const double iw = 1.0 / wsum_;
      hred.noalias() -= iw * (out->hpb * out->hpb.transpose());
      ct.noalias() -= iw * (lin.gmb * out->hpb.transpose());  // (Hpm - Hpb Gmb / W)^T, Gmb symmetric
    }
    out->xm.noalias() = lin.gred.inv * ct;
    hred.noalias() -= ct.transpose() * out->xm;
    out->ok = factor_regularised(&hred, &out->hred_inverse);
    out->hred = hred;
  }

  // Inverse of the full 9x9 (6x6 with a fixed background) J^T J from the blocks, in the layout
  // (position, moment, background):
  //   C_pp = Hred^-1;  X = G^-1 Hpl^T: X_m = Gred^-1 C^T, X_b = (Hpb^T - Gmb X_m) / W;
  //   C_lp = -X C_pp;  C_ll = G^-1 + X C_pp X^T, with G^-1 from its Schur complement Gred.
  // Singular (an unobservable direction) when a pivot^2 falls below 1e-14 of the largest diagonal.
  void full_inverse(const Linear& lin, const JacobianBlocks& b, Information* out) const {
    if (!lin.ok || !b.ok) return;
    double max_diag = std::max(b.hpp.diagonal().maxCoeff(), lin.gmm.diagonal().maxCoeff());
    if constexpr (kFreeBackground) max_diag = std::max(max_diag, wsum_);
    if (!(max_diag > 0) || std::min(b.hred_inverse.min_pivot2(), lin.gred.min_pivot2()) < 1e-14 * max_diag) return;
    const Mat3& cpp = b.hred_inverse.inv;
    const Mat3& gi = lin.gred.inv;
    const Mat3& xm = b.xm;
    const Mat3 cmp = -xm * cpp;
    constexpr int nf = kFreeBackground ? 9 : 6;
    out->inverse.resize(nf, nf);
    out->inverse.template block<3, 3>(0, 0) = cpp;
    out->inverse.template block<3, 3>(3, 0) = cmp;
    out->inverse.template block<3, 3>(0, 3) = cmp.transpose();
    Mat3 cmm = gi;
    cmm.noalias() -= cmp * xm.transpose();  // + X_m C_pp X_m^T
    out->inverse.template block<3, 3>(3, 3) = cmm;
    if constexpr (kFreeBackground) {
      const double iw = 1.0 / wsum_;
      const Mat3 xb = iw * (b.hpb.transpose() - lin.gmb * xm);
      const Mat3 cbp = -xb * cpp;
      const Mat3 gi_mb = -iw * (gi * lin.gmb);
      Mat3 gi_bb = (iw * iw) * (lin.gmb * gi * lin.gmb);
      gi_bb.diagonal().array() += iw;
      Mat3 cmb = gi_mb;
      cmb.noalias() -= cmp * xb.transpose();
      Mat3 cbb = gi_bb;
      cbb.noalias() -= cbp * xb.transpose();
      out->inverse.template block<3, 3>(6, 0) = cbp;
      out->inverse.template block<3, 3>(0, 6) = cbp.transpose();
      out->inverse.template block<3, 3>(3, 6) = cmb;
      out->inverse.template block<3, 3>(6, 3) = cmb.transpose();
      out->inverse.template block<3, 3>(6, 6) = cbb;
    }
    out->invertible = true;
  }

  Linear& cur() { return lin_[static_cast<std::size_t>(cur_i_)]; }
  Linear& jac() { return lin_[static_cast<std::size_t>(jac_i_)]; }

  const Problem* problem_;
  SensorArrays a_;  // the frame's active sensors; the last linear stage's geometry and residuals
  double wsum_ = 0.0;
  Vec3 bsum_ = Vec3::Zero();
  // The last evaluation and the last one with a Jacobian: two buffers, swapped rather than copied.
  std::array<Linear, 2> lin_;
  int cur_i_ = 0, jac_i_ = 1;
  bool eval_valid_ = false, jac_valid_ = false;
  JacobianBlocks blocks_;  // at jac()
  LmSettings settings_;
  Vec3 params_ = Vec3::Zero();
  bool stepped_ = false;  // the last solve() took LM's untaken step from jac(), to stepped_to_
  Vec3 stepped_to_ = Vec3::Zero();
  double stepped_decrease_ = 0.0;  // the chi2 decrease predicted for that step
};

}  // namespace

std::unique_ptr<SolverBase> make_single_dipole_solver(const Problem* p, const DipoleFitOptions& o) {
  if (p->background_model == BackgroundModel::kFree) return std::make_unique<SingleDipoleSolver<true>>(p, o);
  return std::make_unique<SingleDipoleSolver<false>>(p, o);
}

}  // namespace magtrack::fit_detail
