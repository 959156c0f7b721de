// DipoleFit's full-parameter Levenberg-Marquardt solver: every model, robust losses.
// First: it sets Eigen's GEMM threshold, which must precede every Eigen include (Ceres' too), so that
// the normal equations' 3x9 products and TinySolver's 10x9 ones stay coefficient-based.
#include "dipole_fit_internal.hpp"

#include <ceres/tiny_solver.h>

namespace magtrack::fit_detail {
namespace {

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
    configure_tiny_solver(o, &tiny_);
    params_.setZero(np);
  }

  Summary solve(double* x) override {
    const int np = cost_.problem->num_parameters;
    for (int i = 0; i < np; ++i) params_[i] = x[i];
    cost_.h_valid = false;
    const auto& s = tiny_.Solve(cost_, &params_);
    for (int i = 0; i < np; ++i) x[i] = params_[i];
    return summary_of<Tiny>(s);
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

template <int NP>
std::unique_ptr<SolverBase> make_fixed(const Problem* p, const DipoleFitOptions& o) {
  return std::make_unique<Solver<NP>>(p, o);
}

}  // namespace

std::unique_ptr<SolverBase> make_full_solver(const Problem* p, const DipoleFitOptions& o) {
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

}  // namespace magtrack::fit_detail
