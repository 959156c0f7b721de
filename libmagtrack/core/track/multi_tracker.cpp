#include "magtrack/multi_tracker.hpp"

#include <Eigen/Cholesky>
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>
#include <vector>

#include "base/stats.hpp"
#include "magtrack/cold_start.hpp"
#include "magtrack/error.hpp"
#include "track/track_common.hpp"

namespace magtrack {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

bool finished(const DipoleFitResult& r) {
  return (r.ok() || r.termination == FitTermination::kHitIterationLimit) && std::isfinite(r.chi2);
}

}  // namespace

bool MultiTrackerOptions::IsValid(std::size_t sensors, std::string* error) const {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  if (max_magnets < 1 || max_magnets > kMaxDipoles)
    return fail(fmt::format("max_magnets = {}: must be 1..{}", max_magnets, kMaxDipoles));
  if (!tracker.IsValid(sensors, error)) return false;
  DipoleFitOptions joint = tracker.fit;
  joint.num_dipoles = max_magnets;
  if (3 * static_cast<int>(sensors) <= joint.num_parameters())
    return fail(fmt::format("{} magnets need {} parameters, more than the {} field components of {} sensors allow "
                            "(use more sensors or fewer magnets)",
                            max_magnets, joint.num_parameters(), 3 * sensors, sensors));
  if (!(significance >= 0 && std::isfinite(significance))) return fail("significance must be >= 0");
  if (!(match_position_scale > 0 && std::isfinite(match_position_scale)) ||
      !(match_direction_scale > 0 && std::isfinite(match_direction_scale)) ||
      !(free_slot_cost >= 0 && std::isfinite(free_slot_cost)))
    return fail("match_position_scale and match_direction_scale must be positive, free_slot_cost >= 0");
  return true;
}

struct MultiTracker::Impl {
  // What the tracker remembers of one identity.
  struct Slot {
    bool in_model = false;  // in the last accepted model
    bool ever = false;      // has held a magnet (its last pose is meaningful)
    Dipole last;            // last accepted pose
    Eigen::Vector3d prev_position[2] = {Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero()};
    double prev_time[2] = {0.0, 0.0};
    std::uint64_t prev_sequence[2] = {0, 0};
    int history = 0;
    std::uint64_t frames = 0;
  };
  // The model test's outcome.
  enum class Verdict { kPass, kChi2, kMagnet, kWeak };

  MultiTrackerOptions options;
  ColdStart single;  // the one-magnet cold start and the loss threshold
  std::array<std::unique_ptr<DipoleFit>, kMaxDipoles + 1> fits;  // index: magnets in the model
  int max_n = 1;
  std::size_t k = 0;
  std::vector<double> sensor_s;  // weight / sigma^2 (1/uT^2), 0 = excluded
  FieldFrame residual;
  std::array<Slot, kMaxDipoles> slots{};
  MultiPose pose;
  MultiTrackerCounters counters;
  DipoleFitResult trial, alt, single_result, best;
  DipoleState seed;
  std::array<int, kMaxDipoles> seed_slot{};  // slot of each seed dipole in the warm fit
  int used_sensors = 0;

  static TrackerOptions single_options(const MultiTrackerOptions& o) {
    TrackerOptions t = o.tracker;
    t.fit.num_dipoles = 1;
    return t;
  }

  Impl(SensorArray array, MultiTrackerOptions o) : options(std::move(o)), single(array, single_options(options)) {
    std::string why;
    k = array.size();
    if (options.tracker.fit.num_dipoles != 1) throw Error("MultiTrackerOptions: tracker.fit.num_dipoles must be 1");
    if (!options.IsValid(k, &why)) throw Error("MultiTrackerOptions: " + why);
    max_n = options.max_magnets;
    for (int n = 1; n <= max_n; ++n) {
      DipoleFitOptions f = options.tracker.fit;
      f.num_dipoles = n;
      fits[static_cast<std::size_t>(n)] = std::make_unique<DipoleFit>(array, f);
    }
    sensor_s = track_detail::sensor_weights(array, options.tracker.fit);
    residual = FieldFrame(k);
    make_strict_thresholds();
  }

  const SensorArray& arr() const { return single.array(); }
  double thr(int dof) const { return single.chi2_per_dof_threshold(dof); }
  // The chi-square test proper (the quantile of tail probability loss_tail_probability, Wilson-Hilferty)
  // even when a fixed max_chi2_per_dof accepts fits: the magnet count is chosen by it.
  std::vector<double> strict;
  bool strict_pass(const DipoleFitResult& r) const {
    if (!finished(r) || r.dof < 1) return false;
    return r.chi2_per_dof <= strict[std::min(static_cast<std::size_t>(r.dof), strict.size() - 1)];
  }
  void make_strict_thresholds() {
    strict = stats::chi2_per_dof_thresholds(3 * k, options.tracker.loss_tail_probability);
  }
  bool background_fixed() const { return options.tracker.fit.background_model == BackgroundModel::kFixed; }
  double expected_magnitude() const {
    const DipoleFitOptions& f = options.tracker.fit;
    return f.moment_model == MomentModel::kKnownMagnitude ? f.moment_magnitude : options.tracker.expected_moment;
  }
  int parameters(int n) const {
    DipoleFitOptions f = options.tracker.fit;
    f.num_dipoles = n;
    return f.num_parameters();
  }

  // Size, finiteness and enough components for one magnet; counts the sensors in use.
  bool load(const FieldFrame& frame) {
    used_sensors = 0;
    if (frame.valid.size() != k || static_cast<std::size_t>(frame.field.cols()) != k || frame.field.rows() != 3) return false;
    for (std::size_t i = 0; i < k; ++i) {
      if (frame.valid[i] == 0) continue;
      if (!frame.field.col(static_cast<Eigen::Index>(i)).allFinite()) return false;
      if (sensor_s[i] > 0) ++used_sensors;
    }
    return 3 * used_sensors > parameters(1);
  }

  // The background-only model: chi2, dof and B0 (T).
  double background_only(const FieldFrame& frame, Eigen::Vector3d* b0, int* dof) const {
    double s_sum = 0.0;
    Eigen::Vector3d sb = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < k; ++i) {
      if (frame.valid[i] == 0 || sensor_s[i] <= 0) continue;
      s_sum += sensor_s[i];
      sb += sensor_s[i] * frame.field.col(static_cast<Eigen::Index>(i)) * 1e6;
    }
    Eigen::Vector3d mean = sb / s_sum;
    if (background_fixed()) mean = options.tracker.fit.background_vector * 1e6;
    double chi2 = 0.0;
    for (std::size_t i = 0; i < k; ++i) {
      if (frame.valid[i] == 0 || sensor_s[i] <= 0) continue;
      chi2 += sensor_s[i] * (frame.field.col(static_cast<Eigen::Index>(i)) * 1e6 - mean).squaredNorm();
    }
    *dof = 3 * used_sensors - (background_fixed() ? 0 : 3);
    *b0 = mean * 1e-6;
    return chi2;
  }

  // One magnet's own tests (see the header comment), its significance apart.
  bool magnet_ok(const DipoleEstimate& e) const {
    const TrackerOptions& t = options.tracker;
    if (!e.position.allFinite() || !(e.moment_magnitude >= t.min_moment)) return false;
    const double expected = expected_magnitude();
    if (t.max_moment_ratio > 0 && expected > 0 && e.moment_magnitude > t.max_moment_ratio * expected) return false;
    for (int a = 0; a < 3; ++a) {
      const double sig = e.sigma_position[a];
      const double g = std::max(t.volume_margin, std::isfinite(sig) ? 3.0 * sig : 0.0);
      if (e.position[a] < t.volume_min[a] - g || e.position[a] > t.volume_max[a] + g) return false;
    }
    return true;
  }
  // The Wald statistic of magnet j's moment against zero, sqrt(m^T C_mm^-1 m) (C_mm: its block of the
  // fit's covariance): how many sigmas the magnet stands above none. Infinite without a covariance (or a
  // known |m|, whose block is singular: the magnet is there by assumption).
  static double significance(const DipoleFitResult& r, int j) {
    const auto o = static_cast<Eigen::Index>(6 * j + 3);
    if (r.covariance.rows() < o + 3) return kInf;
    const Eigen::Matrix3d c = r.covariance.block<3, 3>(o, o);
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(c);
    if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 0)) return kInf;
    const Eigen::Vector3d& m = r.dipoles[static_cast<std::size_t>(j)].moment;
    const double w = m.dot(ldlt.solve(m));
    return std::isfinite(w) && w >= 0 ? std::sqrt(w) : kInf;
  }

  // The model test; *bad: the failing magnet (kMagnet), or the least significant one (kWeak).
  Verdict test(const DipoleFitResult& r, int* bad) const {
    if (!finished(r) || r.num_dipoles < 1 || !(r.chi2_per_dof <= thr(r.dof))) return Verdict::kChi2;
    int weakest = -1;
    double weakest_sig = kInf;
    for (int j = 0; j < r.num_dipoles; ++j) {
      if (!magnet_ok(r.dipoles[static_cast<std::size_t>(j)])) {
        if (bad != nullptr) *bad = j;
        return Verdict::kMagnet;
      }
      const double sig = significance(r, j);
      if (sig < weakest_sig) {
        weakest = j;
        weakest_sig = sig;
      }
    }
    if (weakest >= 0 && weakest_sig < options.significance) {
      if (bad != nullptr) *bad = weakest;
      return Verdict::kWeak;
    }
    return Verdict::kPass;
  }
  // A model that may be accepted: it passes, or its weakest magnet is still needed (kWeak: the model
  // without it is tried where that can help; see warm()).
  bool passes(const DipoleFitResult& r) const {
    const Verdict v = test(r, nullptr);
    return v == Verdict::kPass || v == Verdict::kWeak;
  }
  // Ranks a above b: passes, then passes the chi-square, then the lower chi2/dof.
  int rank(const DipoleFitResult& r) const {
    const Verdict v = test(r, nullptr);
    return v == Verdict::kPass || v == Verdict::kWeak ? 2 : (v == Verdict::kMagnet ? 1 : 0);
  }
  bool better(const DipoleFitResult& a, const DipoleFitResult& b) const {
    const int ra = rank(a), rb = rank(b);
    if (ra != rb) return ra > rb;
    const double ca = finished(a) ? a.chi2_per_dof : kInf, cb = finished(b) ? b.chi2_per_dof : kInf;
    return ca < cb;
  }

  // residual = frame minus the field of `state`'s dipoles, except dipole `skip` (background kept).
  void make_residual(const FieldFrame& frame, const DipoleState& state, int skip) {
    residual.sequence = frame.sequence;
    residual.time = frame.time;
    residual.temperature_c = frame.temperature_c;
    const auto& sensors = arr().sensors;
    for (std::size_t i = 0; i < k; ++i) {
      residual.valid[i] = frame.valid[i];
      Eigen::Vector3d b = frame.field.col(static_cast<Eigen::Index>(i));
      if (frame.valid[i] != 0)
        for (int j = 0; j < state.num_dipoles; ++j)
          if (j != skip) b -= dipole_field(sensors[i].position, state.dipoles[static_cast<std::size_t>(j)]);
      residual.field.col(static_cast<Eigen::Index>(i)) = b;
    }
  }

  // The next magnet on the frame minus `state`'s magnets (all but `skip`), by the one-magnet cold start.
  bool find_one(const FieldFrame& frame, const DipoleState& state, int skip, int* fits_used, Dipole* found,
                Eigen::Vector3d* b0) {
    make_residual(frame, state, skip);
    single.search(residual, &single_result);
    *fits_used += 1;
    if (single_result.num_dipoles != 1 || !single_result.dipoles[0].position.allFinite() ||
        !single_result.dipoles[0].moment.allFinite())
      return false;
    found->position = single_result.dipoles[0].position;
    found->moment = single_result.dipoles[0].moment;
    *b0 = single_result.background;
    return true;
  }

  // Joint fit of `seed` into *out; counts the fit.
  void joint(const FieldFrame& frame, const DipoleState& s, int* fits_used, DipoleFitResult* out) {
    fits[static_cast<std::size_t>(s.num_dipoles)]->fit(frame, s, out);
    ++*fits_used;
  }

  // Joint fit of `cur` (n - 1 magnets) plus `extra` as magnet n; keeps it in `trial` when better.
  void try_joint(const FieldFrame& frame, const DipoleState& cur, const Dipole& extra, int* fits_used, bool* have) {
    seed = cur;
    seed.num_dipoles = cur.num_dipoles + 1;
    seed.dipoles[static_cast<std::size_t>(cur.num_dipoles)] = extra;
    joint(frame, seed, fits_used, &alt);
    if (!*have || better(alt, trial)) {
      trial = alt;
      *have = true;
    }
  }

  // Cold start, strongest first, from the n0 magnets of `start` (n0 = 0: no prior). Each step seeds the
  // joint fit of one more magnet from the best local minima of the one-magnet grid on the frame minus
  // the magnets found so far (then from the one-magnet cold start there, then from pairs of the whole
  // frame's minima, then one round of finding each magnet again). The best model in `best`; true when it
  // passes the model test.
  bool greedy(const FieldFrame& frame, const DipoleState& start, int* fits_used) {
    DipoleState cur = start;
    bool have_best = false;
    for (int n = start.num_dipoles + 1; n <= max_n; ++n) {
      if (3 * used_sensors <= parameters(n)) break;
      bool have = false;
      if (n == 1) {
        Dipole one;
        Eigen::Vector3d b0;
        if (!find_one(frame, cur, -1, fits_used, &one, &b0)) break;
        trial = single_result;
        have = true;
      } else {
        make_residual(frame, cur, -1);
        const int nc = single.grid_minima(residual, kCandidates, candidates.data());
        for (int c = 0; c < nc && !(have && passes(trial)); ++c) try_joint(frame, cur, candidates[static_cast<std::size_t>(c)].dipoles[0], fits_used, &have);
        Dipole next;
        Eigen::Vector3d b0;
        if (!(have && passes(trial)) && find_one(frame, cur, -1, fits_used, &next, &b0)) try_joint(frame, cur, next, fits_used, &have);
        if (!(have && passes(trial)) && n == 2) pairs(frame, fits_used, &have);
        if (have && !passes(trial)) refine_each(frame, fits_used);
      }
      if (!have) break;
      if (!have_best || better(trial, best)) {
        best = trial;
        have_best = true;
      }
      if (passes(trial) && (strict_pass(trial) || n == max_n)) {
        best = trial;
        return true;
      }
      if (!(finished(trial) && trial.num_dipoles == n)) break;
      cur = trial.state();
    }
    return have_best && passes(best);  // a model the strict test would grow, when no larger one did better
  }

  // Two magnets from pairs of the whole frame's best one-magnet grid minima.
  void pairs(const FieldFrame& frame, int* fits_used, bool* have) {
    const int nc = single.grid_minima(frame, kCandidates, candidates.data());
    DipoleState one;
    one.num_dipoles = 1;
    for (int i = 0; i < nc; ++i)
      for (int j = i + 1; j < nc; ++j) {
        one.dipoles[0] = candidates[static_cast<std::size_t>(i)].dipoles[0];
        one.background = candidates[static_cast<std::size_t>(i)].background;
        try_joint(frame, one, candidates[static_cast<std::size_t>(j)].dipoles[0], fits_used, have);
        if (passes(trial)) return;
      }
  }
  static constexpr int kCandidates = 6;
  std::array<DipoleState, kCandidates> candidates{};

  // One round over the magnets of `trial`: each found again against the frame minus the others, then
  // the joint fit; an improvement replaces `trial`.
  void refine_each(const FieldFrame& frame, int* fits_used) {
    const int n = trial.num_dipoles;
    if (!trial.dipoles[0].position.allFinite()) return;
    for (int j = 0; j < n; ++j) {
      const DipoleState base = trial.state();
      Dipole again;
      Eigen::Vector3d b0;
      if (!find_one(frame, base, j, fits_used, &again, &b0)) continue;
      seed = base;
      seed.dipoles[static_cast<std::size_t>(j)] = again;
      joint(frame, seed, fits_used, &alt);
      if (better(alt, trial)) trial = alt;
      if (passes(trial)) return;
    }
  }

  // Predicted position of a slot (constant velocity from its last two poses).
  Eigen::Vector3d predicted(const Slot& s, const FieldFrame& frame) const {
    if (s.history < 2) return s.last.position;
    const double dt01 = s.prev_time[1] - s.prev_time[0];
    const double dt12 = frame.time - s.prev_time[1];
    double ratio = 1.0;
    if (dt01 > 0 && dt12 > 0 && std::isfinite(dt01) && std::isfinite(dt12)) {
      ratio = dt12 / dt01;
    } else if (s.prev_sequence[1] > s.prev_sequence[0] && frame.sequence > s.prev_sequence[1]) {
      ratio = static_cast<double>(frame.sequence - s.prev_sequence[1]) /
              static_cast<double>(s.prev_sequence[1] - s.prev_sequence[0]);
    }
    ratio = std::min(ratio, 10.0);
    return s.prev_position[1] + ratio * (s.prev_position[1] - s.prev_position[0]);
  }

  // Matching cost of a fitted magnet to a slot.
  double cost(const DipoleEstimate& e, int slot, const FieldFrame& frame) const {
    const Slot& s = slots[static_cast<std::size_t>(slot)];
    if (!s.ever) return options.free_slot_cost;
    const double dp = (e.position - predicted(s, frame)).norm() / options.match_position_scale;
    const double n = s.last.moment.norm();
    const Eigen::Vector3d u = n > 0 ? Eigen::Vector3d(s.last.moment / n) : Eigen::Vector3d::UnitZ();
    const double du = (e.direction - u).norm() / options.match_direction_scale;
    return dp * dp + du * du;
  }

  // The assignment of the fit's n magnets to slots with the least total cost (exhaustive: <= 4! ways).
  void assign(const DipoleFitResult& r, const FieldFrame& frame, std::array<int, kMaxDipoles>* slot_of) const {
    std::array<double, kMaxDipoles * kMaxDipoles> c{};
    const int n = std::min(r.num_dipoles, kMaxDipoles);
    for (int j = 0; j < n; ++j)
      for (int s = 0; s < max_n; ++s)
        c[static_cast<std::size_t>(j * kMaxDipoles + s)] = cost(r.dipoles[static_cast<std::size_t>(j)], s, frame);
    std::array<int, kMaxDipoles> cur{}, best_map{};
    double best_cost = kInf;
    std::array<bool, kMaxDipoles> used{};
    // Depth-first over injective maps dipole -> slot.
    auto search = [&](auto&& self, int j, double acc) -> void {
      if (acc >= best_cost) return;
      if (j >= n || j >= kMaxDipoles) {
        best_cost = acc;
        best_map = cur;
        return;
      }
      for (int s = 0; s < max_n; ++s) {
        if (used[static_cast<std::size_t>(s)]) continue;
        used[static_cast<std::size_t>(s)] = true;
        cur[static_cast<std::size_t>(j)] = s;
        self(self, j + 1, acc + c[static_cast<std::size_t>(j * kMaxDipoles + s)]);
        used[static_cast<std::size_t>(s)] = false;
      }
    };
    search(search, 0, 0.0);
    *slot_of = best_map;
  }

  // Accepts `r` as this frame's model: identities, statuses, slot histories.
  const MultiPose& accept(const DipoleFitResult& r, const FieldFrame& frame, TrackStatus status) {
    pose.fit = r;
    pose.status = status;
    pose.num_magnets = r.num_dipoles;
    std::array<int, kMaxDipoles> slot_of{};
    slot_of.fill(-1);
    assign(r, frame, &slot_of);
    std::array<int, kMaxDipoles> dipole_of{};
    dipole_of.fill(-1);
    for (int j = 0; j < r.num_dipoles; ++j) dipole_of[static_cast<std::size_t>(slot_of[static_cast<std::size_t>(j)])] = j;
    int added = 0, dropped = 0;
    for (int s = 0; s < max_n; ++s) {
      Slot& slot = slots[static_cast<std::size_t>(s)];
      MagnetTrack& m = pose.magnets[static_cast<std::size_t>(s)];
      const int j = dipole_of[static_cast<std::size_t>(s)];
      m.dipole = j;
      if (j < 0) {
        if (slot.in_model) ++dropped;
        slot.in_model = false;
        slot.history = 0;
        slot.frames = 0;
        m.status = TrackStatus::kMagnetAbsent;
        m.frames = 0;
        m.estimate = DipoleEstimate{};
        continue;
      }
      const DipoleEstimate& e = r.dipoles[static_cast<std::size_t>(j)];
      const bool continuing = slot.in_model;
      if (!continuing) ++added;
      // After a full cold start every magnet is found again (its identity, and history, carried on).
      m.status = continuing && !full_cold ? TrackStatus::kTracking : TrackStatus::kReacquired;
      m.estimate = e;
      remember(&slot, e, frame, continuing);
      m.frames = slot.frames;
    }
    counters.magnets_added += static_cast<std::uint64_t>(added);
    if (r.num_dipoles > 0) counters.magnets_dropped += static_cast<std::uint64_t>(dropped);
    if (status == TrackStatus::kTracking) ++counters.tracked; else ++counters.reacquired;
    return pose;
  }

  void remember(Slot* s, const DipoleEstimate& e, const FieldFrame& frame, bool continuing) {
    s->ever = true;
    s->in_model = true;
    s->last.position = e.position;
    s->last.moment = e.moment;
    s->frames = continuing ? s->frames + 1 : 1;
    if (!continuing) s->history = 0;
    if (s->history == 2) {
      s->prev_position[0] = s->prev_position[1];
      s->prev_time[0] = s->prev_time[1];
      s->prev_sequence[0] = s->prev_sequence[1];
      s->history = 1;
    }
    const auto h = static_cast<std::size_t>(s->history);
    s->prev_position[h] = e.position;
    s->prev_time[h] = frame.time;
    s->prev_sequence[h] = frame.sequence;
    ++s->history;
  }

  // Every slot out of the model with `status` (kLost, kMagnetAbsent, kInvalidFrame keeps the model).
  void all_out(TrackStatus status) {
    for (int s = 0; s < max_n; ++s) {
      Slot& slot = slots[static_cast<std::size_t>(s)];
      MagnetTrack& m = pose.magnets[static_cast<std::size_t>(s)];
      m.status = status;
      m.dipole = -1;
      m.estimate = DipoleEstimate{};
      m.frames = 0;
      if (status == TrackStatus::kInvalidFrame) continue;
      slot.in_model = false;
      slot.history = 0;
      slot.frames = 0;
    }
    pose.num_magnets = 0;
  }

  void set_background_pose(const Eigen::Vector3d& b0, double chi2, int dof) {
    DipoleFitResult& r = pose.fit;
    r = DipoleFitResult{};
    r.termination = FitTermination::kConverged;
    r.num_dipoles = 0;
    r.background = b0;
    r.chi2 = chi2;
    r.num_residuals = 3 * used_sensors;
    r.num_parameters = r.num_residuals - dof;
    r.dof = dof;
    r.chi2_per_dof = dof > 0 ? chi2 / dof : kNaN;
    r.initial_chi2 = chi2;
    r.residual_rms = kNaN;
  }

  // The warm seed of the n slots in the model (slot order), predicted or at the last poses.
  int warm_seed(const FieldFrame& frame, bool predict) {
    int n = 0;
    seed.background = last_background;
    for (int s = 0; s < max_n; ++s) {
      const Slot& slot = slots[static_cast<std::size_t>(s)];
      if (!slot.in_model) continue;
      Dipole& d = seed.dipoles[static_cast<std::size_t>(n)];
      d = slot.last;
      if (predict) d.position = predicted(slot, frame);
      seed_slot[static_cast<std::size_t>(n)] = s;
      ++n;
    }
    seed.num_dipoles = n;
    return n;
  }
  Eigen::Vector3d last_background = Eigen::Vector3d::Zero();
  bool full_cold = false;  // this frame's model comes from a cold start with no prior

  // The warm path; true when a model was accepted (pose filled).
  bool warm(const FieldFrame& frame) {
    const int n = warm_seed(frame, true);
    if (n == 0) return false;
    joint(frame, seed, &pose.fits, &trial);
    bool any_history = false;
    for (int s = 0; s < max_n; ++s) any_history = any_history || slots[static_cast<std::size_t>(s)].history >= 2;
    if (!passes(trial) && any_history) {
      warm_seed(frame, false);
      joint(frame, seed, &pose.fits, &alt);
      if (better(alt, trial)) trial = alt;
    }
    int bad = -1;
    const Verdict v = test(trial, &bad);
    if (v == Verdict::kPass && !strict_pass(trial) && n < max_n) {
      // Accepted, but the chi-square test proper says the model explains too little: one more magnet?
      const DipoleFitResult warm_fit = trial;
      pose.cold_start = true;
      ++counters.cold_starts;
      if (greedy(frame, warm_fit.state(), &pose.fits) && best.num_dipoles > n && test(best, nullptr) == Verdict::kPass) {
        accept(best, frame, TrackStatus::kReacquired);
        return true;
      }
      trial = warm_fit;
    }
    if (v == Verdict::kPass) {
      accept(trial, frame, TrackStatus::kTracking);
      return true;
    }
    if ((v == Verdict::kMagnet || v == Verdict::kWeak) && n >= 2) {
      // A magnet has left (outside the volume, or not significant): the model without it, accepted
      // when it passes; a weak magnet the smaller model cannot do without stays.
      seed = trial.state();
      for (int j = bad; j + 1 < n; ++j) seed.dipoles[static_cast<std::size_t>(j)] = seed.dipoles[static_cast<std::size_t>(j + 1)];
      seed.num_dipoles = n - 1;
      joint(frame, seed, &pose.fits, &alt);
      // A weak magnet goes only when the model without it passes the chi-square test proper.
      if (passes(alt) && (v == Verdict::kMagnet || strict_pass(alt))) {
        accept(alt, frame, TrackStatus::kTracking);
        return true;
      }
    }
    if (v == Verdict::kWeak) {
      accept(trial, frame, TrackStatus::kTracking);
      return true;
    }
    if (v == Verdict::kChi2 && finished(trial) && trial.num_dipoles == n) {
      // A magnet the warm fit lost (a close pass can pull two fits into one minimum): find each magnet
      // again against the frame minus the others, identities kept.
      refine_each(frame, &pose.fits);
      if (passes(trial)) {
        accept(trial, frame, TrackStatus::kTracking);
        return true;
      }
    }
    if (v == Verdict::kChi2 && n < max_n && finished(trial)) {
      // The model explains too little: a magnet has come in. Look for it from the warm fit.
      pose.cold_start = true;
      ++counters.cold_starts;
      if (greedy(frame, trial.state(), &pose.fits)) {
        accept(best, frame, TrackStatus::kReacquired);
        return true;
      }
    }
    return false;
  }

  const MultiPose& update(const FieldFrame& frame) {
    ++counters.frames;
    pose.sequence = frame.sequence;
    pose.time = frame.time;
    pose.cold_start = false;
    full_cold = false;
    pose.fits = 0;
    pose.background_only_chi2_per_dof = kNaN;
    if (!load(frame)) {
      pose.status = TrackStatus::kInvalidFrame;
      pose.fit.termination = FitTermination::kInvalidInput;
      pose.fit.num_dipoles = 0;
      all_out(TrackStatus::kInvalidFrame);
      ++counters.invalid;
      return pose;
    }
    Eigen::Vector3d b0;
    int dof = 0;
    const double chi2 = background_only(frame, &b0, &dof);
    pose.background_only_chi2_per_dof = dof > 0 ? chi2 / dof : kNaN;
    if (dof > 0 && chi2 / dof <= thr(dof)) {
      int dropped = 0;
      for (int s = 0; s < max_n; ++s) dropped += slots[static_cast<std::size_t>(s)].in_model ? 1 : 0;
      set_background_pose(b0, chi2, dof);
      all_out(TrackStatus::kMagnetAbsent);
      pose.status = TrackStatus::kMagnetAbsent;
      last_background = b0;
      ++counters.absent;
      return pose;
    }
    if (warm(frame)) {
      last_background = pose.fit.background;
      return pose;
    }
    if (!pose.cold_start) ++counters.cold_starts;
    pose.cold_start = true;
    full_cold = true;
    DipoleState none;
    none.num_dipoles = 0;
    none.background = b0;
    if (greedy(frame, none, &pose.fits)) {
      accept(best, frame, TrackStatus::kReacquired);
      last_background = pose.fit.background;
      return pose;
    }
    pose.fit = best;
    pose.status = TrackStatus::kLost;
    all_out(TrackStatus::kLost);
    ++counters.losses;
    return pose;
  }
};

MultiTracker::MultiTracker(SensorArray array, MultiTrackerOptions options)
    : impl_(std::make_unique<Impl>(std::move(array), std::move(options))) {}
MultiTracker::~MultiTracker() = default;
MultiTracker::MultiTracker(MultiTracker&&) noexcept = default;
MultiTracker& MultiTracker::operator=(MultiTracker&&) noexcept = default;

const MultiPose& MultiTracker::update(const FieldFrame& frame) noexcept { return impl_->update(frame); }

void MultiTracker::reset() {
  for (auto& s : impl_->slots) s = Impl::Slot{};
}

bool MultiTracker::cold_start(const FieldFrame& frame, DipoleFitResult* result) {
  Impl& m = *impl_;
  if (!m.load(frame)) {
    result->termination = FitTermination::kInvalidInput;
    result->num_dipoles = 0;
    return false;
  }
  Eigen::Vector3d b0;
  int dof = 0;
  const double chi2 = m.background_only(frame, &b0, &dof);
  if (dof > 0 && chi2 / dof <= m.thr(dof)) {
    *result = DipoleFitResult{};
    result->termination = FitTermination::kConverged;
    result->background = b0;
    result->chi2 = chi2;
    result->dof = dof;
    result->chi2_per_dof = chi2 / dof;
    return true;
  }
  DipoleState none;
  none.num_dipoles = 0;
  int fits = 0;
  const bool ok = m.greedy(frame, none, &fits);
  *result = m.best;
  return ok;
}

const MultiPose& MultiTracker::pose() const { return impl_->pose; }
const MultiTrackerCounters& MultiTracker::counters() const { return impl_->counters; }
DipoleFit& MultiTracker::fit(int n) {
  if (n < 1 || n > impl_->max_n) throw Error(fmt::format("MultiTracker::fit({}): must be 1..{}", n, impl_->max_n));
  return *impl_->fits[static_cast<std::size_t>(n)];
}
const MultiTrackerOptions& MultiTracker::options() const { return impl_->options; }
const SensorArray& MultiTracker::array() const { return impl_->arr(); }
double MultiTracker::chi2_per_dof_threshold(int dof) const { return impl_->thr(dof); }

}  // namespace magtrack
