// MotionFilter: a Kalman filter on one magnet's pose (position and moment vector) over the frames of a
// track, with each fit's covariance as the measurement noise, and an optional fixed-lag smoother.
//
// Objective: smoothed poses (the minimum-variance estimate given the fits so far, or, with the smoother,
// given `smoother_lag` frames more), and a prediction for the next frame's warm start.
//
// Model (Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to Tracking and Navigation",
// 2001, Sections 6.3 and 6.5): per axis a chain of derivatives driven by a white noise that is constant
// over each frame interval dt:
//   kConstantVelocity:     state (p, v),    p' = v, v' = a,    a piecewise constant, sigma_a per axis
//                          (m/s^2): Q = sigma_a^2 g g^T, g = (dt^2/2, dt);
//   kConstantAcceleration: state (p, v, a), a' = j,            j piecewise constant, sigma_j (m/s^3):
//                          g = (dt^3/6, dt^2/2, dt).
// The moment vector m has the same model with the noise sigma * |m| (sigma in rad/s^2 or rad/s^3: the
// direction's angular acceleration or jerk). Position and moment are two independent filters (the
// fit's position-moment cross-covariance is not used: the estimate stays unbiased, only slightly less
// efficient than a joint filter). Measurement: the fit's position and moment, noise R = the 3x3 blocks
// of the fit's covariance.
//
// Robustness: an innovation whose chi-square (3 dof) exceeds the gate (tail probability
// gate_probability) means the motion model failed (a knock, a jump): that filter (position or moment)
// restarts at the measurement (the fit, which passed the tracker's own chi-square test, is trusted
// over the model). A gap of more than max_gap seconds restarts both.
//
// Smoother: Rauch-Tung-Striebel over the last smoother_lag + 1 frames, recomputed at every frame (cost
// O(lag)); it never crosses a restart or a frame without a fit. Its estimate of frame n is final at
// frame n + lag (smoothed()), and finish() gives the last lag frames at the end of a recording.
//
// Limits: the model is linear in the moment vector (a rotation is followed as a curve of m, fine while
// the direction turns by much less than a radian per frame). Real time: after construction nothing
// allocates, locks or throws.
#pragma once

#include "magtrack/export.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <string_view>

#include "magtrack/dipole_fit.hpp"
#include "magtrack/dipole_model.hpp"

namespace magtrack {

enum class MotionModel : std::uint8_t {
  kNone,                  // no filter: the tracker warm starts from the last fit
  kConstantVelocity,      // "cv"
  kConstantAcceleration,  // "ca"
};
MAGTRACK_EXPORT const char* to_string(MotionModel m);  // "none", "cv", "ca"
// "none", "cv", "ca" (also "constant-velocity", "constant-acceleration"); false for anything else.
MAGTRACK_EXPORT bool parse_motion_model(std::string_view text, MotionModel* out);

struct MAGTRACK_EXPORT MotionFilterOptions {
  MotionModel model = MotionModel::kNone;
  // The driving noise (see the header comment). 0: the model's default: cv 2 m/s^2 and 200 rad/s^2,
  // ca 50 m/s^3 and 5000 rad/s^3 (the circle of 10 mm at 2 turns/s has 1.6 m/s^2, 20 m/s^3 and
  // 160 rad/s^2; larger values follow faster motion and smooth less).
  double position_noise = 0.0;
  double direction_noise = 0.0;
  // Innovation gate: chi-square tail probability (3 dof); beyond, the filter restarts at the fit.
  double gate_probability = 1e-6;
  // Frame interval used when the frame times do not increase (times dt = sequence difference), s.
  double default_period = 0.01;
  // A longer gap between fits (s) restarts the filter.
  double max_gap = 0.5;
  // The first fit's derivatives are unknown: their 1-sigma (speed m/s, acceleration m/s^2; rotation
  // rate rad/s, angular acceleration rad/s^2).
  double initial_speed = 1.0;
  double initial_acceleration = 30.0;
  double initial_rotation_rate = 30.0;
  double initial_angular_acceleration = 1000.0;
  // Fixed-lag smoother: frames of lag (0: off). At most kMaxSmootherLag.
  int smoother_lag = 0;
  static constexpr int kMaxSmootherLag = 1000;

  double position_noise_or_default() const;
  double direction_noise_or_default() const;
  bool IsValid(std::string* error = nullptr) const;
};

// The filter's (or smoother's) estimate of one frame.
struct MAGTRACK_EXPORT MotionEstimate {
  static constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  bool valid = false;            // false: no estimate for this frame (no fit, or the filter is off)
  std::uint64_t sequence = 0;
  double time = 0.0;
  Eigen::Vector3d position = Eigen::Vector3d::Constant(kNaN);      // m
  Eigen::Vector3d velocity = Eigen::Vector3d::Constant(kNaN);      // m/s
  Eigen::Vector3d acceleration = Eigen::Vector3d::Constant(kNaN);  // m/s^2 (0 with cv)
  Eigen::Vector3d moment = Eigen::Vector3d::Constant(kNaN);        // A m^2
  Eigen::Vector3d moment_rate = Eigen::Vector3d::Constant(kNaN);   // A m^2 / s
  Eigen::Matrix3d position_covariance = Eigen::Matrix3d::Constant(kNaN);  // m^2
  Eigen::Matrix3d moment_covariance = Eigen::Matrix3d::Constant(kNaN);    // (A m^2)^2
  Eigen::Vector3d sigma_position = Eigen::Vector3d::Constant(kNaN);       // m
  double innovation_chi2 = kNaN;  // of the position innovation (3 dof); NaN at a (re)start
  bool restarted = false;         // this frame (re)started the filter
};

struct MAGTRACK_EXPORT MotionFilterCounters {
  std::uint64_t updates = 0;   // fits incorporated
  std::uint64_t restarts = 0;  // starts and restarts (gate, gap, after a loss)
  std::uint64_t gated = 0;     // restarts because the innovation failed the gate
};

class MAGTRACK_EXPORT MotionFilter {
 public:
  // Throws magtrack::Error when the options are invalid. Allocates the smoother's window here.
  explicit MotionFilter(MotionFilterOptions options = {});
  ~MotionFilter();
  MotionFilter(MotionFilter&&) noexcept;
  MotionFilter& operator=(MotionFilter&&) noexcept;

  bool enabled() const;  // options.model != kNone
  bool active() const;   // a state exists (a fit since the last reset)

  // The predicted position and moment at (time, sequence); false (out untouched) without a state.
  bool predict(double time, std::uint64_t sequence, Dipole* out) const noexcept;
  // Incorporates one fit (its position, moment and covariance; a fit without covariance is taken with
  // its sigma_position, or 1 mm, and restarts the filter). Returns the filtered estimate.
  const MotionEstimate& update(const DipoleFitResult& fit, double time, std::uint64_t sequence) noexcept;
  // A frame without a fit: the state is dropped (the next fit restarts the filter); the smoother
  // records the frame as a gap.
  void miss(double time, std::uint64_t sequence) noexcept;
  // Forgets the state (as miss, without a smoother entry).
  void reset() noexcept;

  const MotionEstimate& estimate() const;  // the last update()'s (invalid after miss/reset)
  // Smoother: the final estimate of the frame smoother_lag frames before the last update()/miss()
  // (invalid while fewer frames have been seen, for a gap, or when the smoother is off).
  const MotionEstimate& smoothed() const;
  // At the end of a recording: the smoothed estimates of the frames still in the window, oldest first,
  // one per call (true while one was written to *out). Then the window is empty.
  bool finish(MotionEstimate* out) noexcept;

  const MotionFilterCounters& counters() const;
  const MotionFilterOptions& options() const;

 private:
  struct MAGTRACK_HIDDEN Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace magtrack
