// MotionFilter: see motion_filter.hpp for the model and its source.
#include "magtrack/motion_filter.hpp"

#include <Eigen/Dense>
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "magtrack/error.hpp"

namespace magtrack {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Chi-square quantile with upper tail p for 3 dof: bisection on the closed-form tail
// Q(x) = erfc(sqrt(x/2)) + sqrt(2x/pi) exp(-x/2) (construction only).
double chi2_3_upper_quantile(double p) {
  double lo = 0.0, hi = 1000.0;
  for (int i = 0; i < 200; ++i) {
    const double x = 0.5 * (lo + hi);
    const double q = std::erfc(std::sqrt(0.5 * x)) + std::sqrt(2.0 * x / 3.141592653589793) * std::exp(-0.5 * x);
    if (q > p) lo = x; else hi = x;
  }
  return 0.5 * (lo + hi);
}

// The filter for one model: N derivatives per axis (2: cv, 3: ca), state (p, v[, a]) as 3-vectors.
template <int N>
class Engine {
 public:
  static constexpr int S = 3 * N;
  static constexpr std::size_t kN = static_cast<std::size_t>(N);  // array bounds
  using Vec = Eigen::Matrix<double, S, 1>;
  using Mat = Eigen::Matrix<double, S, S>;
  using Gain = Eigen::Matrix<double, S, 3>;

  // One quantity's (position or moment) state.
  struct Block {
    Vec x = Vec::Zero();
    Mat P = Mat::Identity();
  };
  // One frame of the smoother's window.
  struct Step {
    bool measured = false;  // has a filtered estimate
    bool linked[2] = {false, false};  // per block: its prior came from the previous step (no restart)
    bool emitted = false;   // its final smoothed estimate has been handed out
    double dt = 0.0;        // from the previous step
    double time = 0.0;
    std::uint64_t sequence = 0;
    double innovation = kNaN;
    Block filt[2], pred[2];
    // RTS gain to the next step, C = Pf F^T Pp'^-1 (fixed once the next step is filtered).
    Mat gain[2] = {Mat::Zero(), Mat::Zero()};
  };

  Engine(const MotionFilterOptions& o, double gate) : o_(o), gate_(gate) {
    sigma_[0] = o.position_noise_or_default();
    sigma_[1] = o.direction_noise_or_default();
    if (o.smoother_lag > 0) {
      window_.resize(static_cast<std::size_t>(o.smoother_lag) + 1);
      final_.resize(window_.size());
    }
  }

  bool active() const { return have_; }

  bool predict(double time, std::uint64_t sequence, Dipole* out) const {
    if (!have_) return false;
    const double dt = interval(time, sequence);
    const double f[3] = {1.0, dt, 0.5 * dt * dt};
    out->position = extrapolate(state_[0].x, f, 0);
    out->moment = extrapolate(state_[1].x, f, 0);
    return true;
  }

  void update(const DipoleFitResult& fit, double time, std::uint64_t sequence, MotionFilterCounters* c,
              MotionEstimate* est) {
    const DipoleEstimate& d = fit.dipoles[0];
    Eigen::Matrix3d r[2];
    bool have_cov = fit.covariance.rows() >= 6 && fit.covariance.cols() >= 6;
    if (have_cov) {
      r[0] = fit.covariance.block<3, 3>(0, 0);
      r[1] = fit.covariance.block<3, 3>(3, 3);
      have_cov = r[0].allFinite() && r[1].allFinite() && r[0].trace() > 0 && r[1].trace() > 0;
    }
    const Eigen::Vector3d z[2] = {d.position, d.moment};
    const double dt = have_ ? interval(time, sequence) : 0.0;
    // Per block (position, moment): restart at the fit without a state, covariance or after a long gap,
    // and when its innovation fails the gate; else the Kalman update.
    const bool start_all = !have_ || !have_cov || !(dt <= o_.max_gap);
    Step* step = push(time, sequence, dt);
    double nis = kNaN;
    bool restarted[2] = {start_all, start_all};
    for (int b = 0; b < 2 && !start_all; ++b) {
      Block& st = state_[b];  // predicted and updated in place; a gated block restarts below
      const double scale = b == 0 ? 1.0 : std::max(st.x.template head<3>().norm(), 1e-12);
      const bool smoothing = step != nullptr;
      Mat last_filtered;  // for the previous step's RTS gain
      if (smoothing) last_filtered = st.P;
      predict_in_place(&st, dt, sigma_[b] * scale);
      if (smoothing) step->pred[b] = st;
      const double q = update_in_place(&st, z[b], r[b]);
      if (b == 0) nis = q;
      if (!(q <= gate_)) {
        restarted[b] = true;
        if (b == 0) ++c->gated;
        continue;
      }
      if (smoothing) {
        step->linked[b] = true;
        // The previous step's RTS gain: C = Pf F^T Pp^-1 = (Pp^-1 F Pf)^T (Pf, Pp symmetric).
        if (count_ >= 2) {
          const Eigen::LDLT<Mat> ldlt(step->pred[b].P);
          window_[index(count_ - 2)].gain[b] = ldlt.solve(transition(dt) * last_filtered).transpose();
        }
      }
    }
    if (restarted[0]) {
      start_block(z[0], r[0], o_.initial_speed, o_.initial_acceleration, &state_[0]);
      ++c->restarts;
    }
    if (restarted[1]) {
      const double mm = z[1].norm();
      start_block(z[1], r[1], o_.initial_rotation_rate * mm, o_.initial_angular_acceleration * mm, &state_[1]);
    }
    const bool restart = restarted[0];
    have_ = true;
    last_time_ = time;
    last_sequence_ = sequence;
    ++c->updates;
    if (step != nullptr) {
      step->measured = true;
      step->innovation = nis;
      for (int b = 0; b < 2; ++b) step->filt[b] = state_[b];
    }
    fill(state_[0], state_[1], time, sequence, nis, restart, est);
    smooth_oldest();
  }

  void miss(double time, std::uint64_t sequence) {
    have_ = false;
    push(time, sequence, 0.0);
    smooth_oldest();
  }

  void reset() { have_ = false; }

  const MotionEstimate& smoothed() const { return smoothed_; }

  bool finish(MotionEstimate* out) {
    if (window_.empty() || count_ == 0) return false;
    if (!finishing_) {
      // One backward pass over the whole window, kept for the calls that hand it out.
      finishing_ = true;
      backward(0, &final_);
    }
    while (count_ > 0) {
      const std::size_t i = index(0);
      Step& s = window_[i];
      const MotionEstimate& e = final_[i];
      const bool was_emitted = s.emitted;
      head_ = (head_ + 1) % window_.size();
      --count_;
      if (was_emitted) continue;
      *out = e;
      if (!s.measured) {
        *out = MotionEstimate{};
        out->sequence = s.sequence;
        out->time = s.time;
      }
      return true;
    }
    return false;
  }

 private:
  // The interval from the last fit, s: by the frame times, else by sequence numbers.
  double interval(double time, std::uint64_t sequence) const {
    const double dt = time - last_time_;
    if (std::isfinite(dt) && dt > 0.0) return dt;
    if (sequence > last_sequence_) return static_cast<double>(sequence - last_sequence_) * o_.default_period;
    return o_.default_period;
  }

  // Derivative i of F x (f as in predict_block).
  static Eigen::Vector3d extrapolate(const Vec& x, const double* f, int i) {
    Eigen::Vector3d xi = x.template segment<3>(3 * i);
    for (int j = i + 1; j < N; ++j) xi.noalias() += f[j - i] * x.template segment<3>(3 * j);
    return xi;
  }

  static Mat transition(double dt) {
    Mat F = Mat::Identity();
    for (int i = 0; i + 1 < N; ++i) F.template block<3, 3>(3 * i, 3 * (i + 1)).diagonal().setConstant(dt);
    if constexpr (N == 3) F.template block<3, 3>(0, 6).diagonal().setConstant(0.5 * dt * dt);
    return F;
  }

  // Piecewise-constant white noise on the highest derivative: Q = sigma^2 g g^T per axis, so block (i, j)
  // of Q is q_ij I3.
  static void process_coefficients(double dt, double sigma, double q[kN][kN]) {
    double g[kN];
    if constexpr (N == 2) {
      g[0] = 0.5 * dt * dt;
      g[1] = dt;
    } else {
      g[0] = dt * dt * dt / 6.0;
      g[1] = 0.5 * dt * dt;
      g[2] = dt;
    }
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < N; ++j) q[i][j] = sigma * sigma * g[i] * g[j];
  }

  // 3x3 block (i, j) of a state covariance.
  static auto blk(Mat& P, int i, int j) { return P.template block<3, 3>(3 * i, 3 * j); }
  static auto blk(const Mat& P, int i, int j) { return P.template block<3, 3>(3 * i, 3 * j); }

  // Copies the upper block triangle onto the lower (the blocks below are never computed).
  static void mirror_upper(Mat* P) {
    for (int i = 0; i < N; ++i)
      for (int j = i + 1; j < N; ++j) blk(*P, j, i) = blk(*P, i, j).transpose();
  }

  // x' = F x, P' = F P F^T + Q, in place. F = F_N (x) I3 (F_N upper triangular, f_ij = dt^(j-i) / (j-i)!),
  // so block (i, j) of P' is sum over k >= i, l >= j of f[k-i] f[l-j] P_kl + q_ij I3: only the blocks
  // i <= j are computed (the 6x6 or 9x9 products would be mostly zeros and mirror images). In place is
  // safe in ascending (i, j) order: block (i, j) reads only blocks (k >= i, l >= j) not yet written.
  static void predict_in_place(Block* b, double dt, double sigma) {
    const double f[3] = {1.0, dt, 0.5 * dt * dt};
    for (int i = 0; i < N; ++i) b->x.template segment<3>(3 * i) = extrapolate(b->x, f, i);
    double q[kN][kN];
    process_coefficients(dt, sigma, q);
    Mat& P = b->P;
    for (int i = 0; i < N; ++i) {
      for (int j = i; j < N; ++j) {
        Eigen::Matrix3d acc = blk(P, i, j);
        for (int k = i; k < N; ++k)
          for (int l = j; l < N; ++l)
            if (k != i || l != j) acc.noalias() += (f[k - i] * f[l - j]) * blk(P, k, l);
        acc.diagonal().array() += q[i][j];
        blk(P, i, j) = acc;
      }
    }
    mirror_upper(&P);
  }

  // Measurement of the first 3 state components, in place; returns the innovation's chi-square
  // (infinite, the block untouched, if the innovation covariance is not positive definite).
  // With H_j = P_0j (the measured row of blocks) and G = S^-1, S = P_00 + R (inverted by cofactors):
  // x_i += H_i^T G y and P_ij -= H_i^T G H_j, on the blocks i <= j.
  static double update_in_place(Block* b, const Eigen::Vector3d& z, const Eigen::Matrix3d& r) {
    Mat& P = b->P;
    Eigen::Matrix3d g;
    if (!spd_inverse(blk(P, 0, 0) + r, &g)) return std::numeric_limits<double>::infinity();
    const Eigen::Vector3d y = z - b->x.template head<3>();
    const Eigen::Vector3d w = g * y;
    Eigen::Matrix3d h[kN], gh[kN];
    for (int j = 0; j < N; ++j) {
      h[j] = blk(P, 0, j);
      gh[j].noalias() = g * h[j];
    }
    for (int i = 0; i < N; ++i) {
      b->x.template segment<3>(3 * i).noalias() += h[i].transpose() * w;
      for (int j = i; j < N; ++j) blk(P, i, j).noalias() -= h[i].transpose() * gh[j];
      blk(P, i, i) = 0.5 * (blk(P, i, i) + blk(P, i, i).transpose()).eval();
    }
    mirror_upper(&P);
    return y.dot(w);
  }

  // Inverse of a symmetric 3x3 matrix by cofactors; false unless it is positive definite and finite.
  static bool spd_inverse(const Eigen::Matrix3d& a, Eigen::Matrix3d* out) {
    const double a00 = a(0, 0), a10 = 0.5 * (a(1, 0) + a(0, 1)), a20 = 0.5 * (a(2, 0) + a(0, 2));
    const double a11 = a(1, 1), a21 = 0.5 * (a(2, 1) + a(1, 2)), a22 = a(2, 2);
    const double c00 = a11 * a22 - a21 * a21, c10 = a20 * a21 - a10 * a22, c20 = a10 * a21 - a20 * a11;
    const double c11 = a00 * a22 - a20 * a20, c21 = a10 * a20 - a00 * a21, c22 = a00 * a11 - a10 * a10;
    const double det = a00 * c00 + a10 * c10 + a20 * c20;
    if (!(a00 > 0.0 && c22 > 0.0 && det > 0.0 && std::isfinite(det))) return false;
    const double id = 1.0 / det;
    *out << c00 * id, c10 * id, c20 * id, c10 * id, c11 * id, c21 * id, c20 * id, c21 * id, c22 * id;
    return out->allFinite();
  }

  static void start_block(const Eigen::Vector3d& z, const Eigen::Matrix3d& r, double s1, double s2, Block* out) {
    out->x.setZero();
    out->x.template head<3>() = z;
    out->P.setZero();
    out->P.template topLeftCorner<3, 3>() = r;
    out->P.template block<3, 3>(3, 3).diagonal().setConstant(s1 * s1);
    if constexpr (N == 3) out->P.template block<3, 3>(6, 6).diagonal().setConstant(s2 * s2);
  }

  static void fill(const Block& p, const Block& m, double time, std::uint64_t sequence, double nis, bool restarted,
                   MotionEstimate* e) {
    e->valid = true;
    e->sequence = sequence;
    e->time = time;
    e->position = p.x.template head<3>();
    e->velocity = p.x.template segment<3>(3);
    e->acceleration = N == 3 ? Eigen::Vector3d(p.x.template segment<3>(3 * (N - 1))) : Eigen::Vector3d::Zero();
    e->moment = m.x.template head<3>();
    e->moment_rate = m.x.template segment<3>(3);
    e->position_covariance = p.P.template topLeftCorner<3, 3>();
    e->moment_covariance = m.P.template topLeftCorner<3, 3>();
    e->sigma_position = e->position_covariance.diagonal().cwiseMax(0.0).cwiseSqrt();
    e->innovation_chi2 = nis;
    e->restarted = restarted;
  }

  // Smoother window (a ring of smoother_lag + 1 steps): appends a step, the oldest dropped when full.
  Step* push(double time, std::uint64_t sequence, double dt) {
    if (window_.empty()) return nullptr;
    finishing_ = false;
    if (count_ == window_.size()) {
      head_ = (head_ + 1) % window_.size();
      --count_;
    }
    Step& s = window_[index(count_)];
    ++count_;
    s = Step{};
    s.time = time;
    s.sequence = sequence;
    s.dt = dt;
    return &s;
  }
  std::size_t index(std::size_t i) const { return (head_ + i) % window_.size(); }

  // When the window is full its oldest step is final: smoothed_ = its RTS estimate.
  void smooth_oldest() {
    if (window_.empty()) return;  // no smoother: smoothed_ stays invalid
    smoothed_ = MotionEstimate{};
    if (count_ < window_.size()) return;
    const Step& oldest = window_[index(0)];
    smoothed_.sequence = oldest.sequence;
    smoothed_.time = oldest.time;
    window_[index(0)].emitted = true;
    if (!oldest.measured) return;
    backward(0, nullptr);
  }

  // Rauch-Tung-Striebel from the newest step back to step `first` (window order). Writes every step's
  // estimate into *all (indexed like window_) or, when all is null, only step first's into smoothed_.
  void backward(std::size_t first, std::vector<MotionEstimate>* all) {
    if (count_ == 0) return;
    Block next[2];
    bool next_valid = false;
    for (std::size_t w = count_; w-- > first;) {
      const std::size_t i = index(w);
      const Step& s = window_[i];
      Block cur[2];
      bool cur_valid = s.measured;
      if (cur_valid) {
        const Step* after = w + 1 < count_ ? &window_[index(w + 1)] : nullptr;
        for (int b = 0; b < 2; ++b) {
          cur[b] = s.filt[b];
          if (!(next_valid && after != nullptr && after->linked[b])) continue;
          // xs = xf + C (xs' - xp');  Ps = Pf + C (Ps' - Pp') C^T, C stored when the next step came.
          const Mat& c = s.gain[b];
          cur[b].x.noalias() += c * (next[b].x - after->pred[b].x);
          const Mat dp = next[b].P - after->pred[b].P;
          const Mat cdp = c * dp;
          cur[b].P.noalias() += cdp * c.transpose();
          cur[b].P = 0.5 * (cur[b].P + cur[b].P.transpose()).eval();
        }
      }
      if (all != nullptr) {
        MotionEstimate& e = (*all)[i];
        e = MotionEstimate{};
        e.sequence = s.sequence;
        e.time = s.time;
        if (cur_valid) fill(cur[0], cur[1], s.time, s.sequence, s.innovation, !s.linked[0], &e);
      } else if (w == first && cur_valid) {
        fill(cur[0], cur[1], s.time, s.sequence, s.innovation, !s.linked[0], &smoothed_);
      }
      next[0] = cur[0];
      next[1] = cur[1];
      next_valid = cur_valid;
    }
  }

  MotionFilterOptions o_;
  double gate_;
  double sigma_[2] = {0.0, 0.0};
  Block state_[2];
  bool have_ = false;
  double last_time_ = 0.0;
  std::uint64_t last_sequence_ = 0;
  std::vector<Step> window_;
  std::vector<MotionEstimate> final_;
  std::size_t head_ = 0, count_ = 0;
  bool finishing_ = false;
  MotionEstimate smoothed_;
};

}  // namespace

const char* to_string(MotionModel m) {
  switch (m) {
    case MotionModel::kNone: return "none";
    case MotionModel::kConstantVelocity: return "cv";
    case MotionModel::kConstantAcceleration: return "ca";
  }
  return "unknown";
}

bool parse_motion_model(std::string_view text, MotionModel* out) {
  if (text == "none") *out = MotionModel::kNone;
  else if (text == "cv" || text == "constant-velocity") *out = MotionModel::kConstantVelocity;
  else if (text == "ca" || text == "constant-acceleration") *out = MotionModel::kConstantAcceleration;
  else return false;
  return true;
}

double MotionFilterOptions::position_noise_or_default() const {
  if (position_noise > 0) return position_noise;
  return model == MotionModel::kConstantAcceleration ? 50.0 : 2.0;
}
double MotionFilterOptions::direction_noise_or_default() const {
  if (direction_noise > 0) return direction_noise;
  return model == MotionModel::kConstantAcceleration ? 5000.0 : 200.0;
}

bool MotionFilterOptions::IsValid(std::string* error) const {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  auto nonneg = [](double v) { return v >= 0.0 && std::isfinite(v); };
  auto positive = [](double v) { return v > 0.0 && std::isfinite(v); };
  if (model != MotionModel::kNone && model != MotionModel::kConstantVelocity &&
      model != MotionModel::kConstantAcceleration)
    return fail("motion model: unknown value");
  if (!nonneg(position_noise)) return fail("motion position_noise must be >= 0 (0: the model's default)");
  if (!nonneg(direction_noise)) return fail("motion direction_noise must be >= 0 (0: the model's default)");
  if (!(gate_probability > 0.0 && gate_probability < 0.5)) return fail("motion gate_probability must be in (0, 0.5)");
  if (!positive(default_period)) return fail("motion default_period must be positive (s)");
  if (!positive(max_gap)) return fail("motion max_gap must be positive (s)");
  if (!positive(initial_speed) || !positive(initial_acceleration) || !positive(initial_rotation_rate) ||
      !positive(initial_angular_acceleration))
    return fail("motion initial_* sigmas must be positive");
  if (smoother_lag < 0 || smoother_lag > kMaxSmootherLag)
    return fail(fmt::format("motion smoother_lag = {}: must be 0..{} frames", smoother_lag, kMaxSmootherLag));
  if (smoother_lag > 0 && model == MotionModel::kNone) return fail("a smoother needs a motion model (cv or ca)");
  return true;
}

struct MotionFilter::Impl {
  MotionFilterOptions options;
  std::unique_ptr<Engine<2>> cv;
  std::unique_ptr<Engine<3>> ca;
  MotionEstimate estimate;
  MotionEstimate none;
  MotionFilterCounters counters;

  explicit Impl(MotionFilterOptions o) : options(std::move(o)) {
    std::string why;
    if (!options.IsValid(&why)) throw Error("MotionFilterOptions: " + why);
    const double gate = chi2_3_upper_quantile(options.gate_probability);
    if (options.model == MotionModel::kConstantVelocity) cv = std::make_unique<Engine<2>>(options, gate);
    if (options.model == MotionModel::kConstantAcceleration) ca = std::make_unique<Engine<3>>(options, gate);
  }
  template <class R, class F>
  R with(F&& f, R fallback) {
    if (cv) return f(*cv);
    if (ca) return f(*ca);
    return fallback;
  }
};

MotionFilter::MotionFilter(MotionFilterOptions options) : impl_(std::make_unique<Impl>(std::move(options))) {}
MotionFilter::~MotionFilter() = default;
MotionFilter::MotionFilter(MotionFilter&&) noexcept = default;
MotionFilter& MotionFilter::operator=(MotionFilter&&) noexcept = default;

bool MotionFilter::enabled() const { return impl_->options.model != MotionModel::kNone; }
bool MotionFilter::active() const {
  return impl_->with([](auto& e) { return e.active(); }, false);
}

bool MotionFilter::predict(double time, std::uint64_t sequence, Dipole* out) const noexcept {
  return impl_->with([&](auto& e) { return e.predict(time, sequence, out); }, false);
}

const MotionEstimate& MotionFilter::update(const DipoleFitResult& fit, double time, std::uint64_t sequence) noexcept {
  Impl& m = *impl_;
  if (fit.num_dipoles < 1 || !fit.dipoles[0].position.allFinite() || !fit.dipoles[0].moment.allFinite()) {
    miss(time, sequence);
    return m.estimate;
  }
  // An engine's update writes every field of the estimate.
  const bool filtered = m.with(
      [&](auto& e) {
        e.update(fit, time, sequence, &m.counters, &m.estimate);
        return true;
      },
      false);
  if (!filtered) m.estimate = MotionEstimate{};
  return m.estimate;
}

void MotionFilter::miss(double time, std::uint64_t sequence) noexcept {
  impl_->estimate = MotionEstimate{};
  impl_->estimate.sequence = sequence;
  impl_->estimate.time = time;
  impl_->with(
      [&](auto& e) {
        e.miss(time, sequence);
        return true;
      },
      false);
}

void MotionFilter::reset() noexcept {
  impl_->estimate = MotionEstimate{};
  impl_->with(
      [](auto& e) {
        e.reset();
        return true;
      },
      false);
}

const MotionEstimate& MotionFilter::estimate() const { return impl_->estimate; }
const MotionEstimate& MotionFilter::smoothed() const {
  const Impl& m = *impl_;
  if (m.cv) return m.cv->smoothed();
  if (m.ca) return m.ca->smoothed();
  return m.none;
}
bool MotionFilter::finish(MotionEstimate* out) noexcept {
  return impl_->with([&](auto& e) { return e.finish(out); }, false);
}
const MotionFilterCounters& MotionFilter::counters() const { return impl_->counters; }
const MotionFilterOptions& MotionFilter::options() const { return impl_->options; }

}  // namespace magtrack
