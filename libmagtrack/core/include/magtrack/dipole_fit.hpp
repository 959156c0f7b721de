// DipoleFit: the least-squares fit of N point dipoles plus a uniform background to one FieldFrame.
//
// Objective (paper Section 10, Eq. 5): minimise sum_k rho(|W_k (B_model(r_k; p) - B_k)|^2) over p, where
// W_k = sqrt(weight_k) / sigma_k whitens each sensor's residual by its noise, and rho is the identity
// (plain least squares, the paper's method), Huber or Cauchy. The model is dipole_model.hpp's field.
//
// Parameters p, per dipole: position (3) and moment (3, or 2 when |m| is known: a direction on the
// sphere, parameterised by a 2-vector in the tangent plane of the starting direction, re-centred at
// every fit so it never meets a pole); then the background (3, or 2 when |B0| is known, or 0 when it is
// given). The paper's fit is 9 parameters (one dipole, both free); 8 and 7 are its reduced variants.
//
// Solver: Levenberg-Marquardt, ceres::TinySolver with an analytic Jacobian, in scaled units (mm, mA m^2,
// uT) for conditioning; everything at this API is SI. When the moments are free, the background free or
// fixed and the loss plain (the paper's fit, and N free magnets), it uses variable projection: the field
// is linear in the moments and B0, so for given positions those are a small linear least-squares solve,
// and TinySolver iterates on the 3N positions alone (Golub-Pereyra, Kaufman's Jacobian). That is the
// same minimiser (same estimator and precision), with fewer iterations (the warm start's moment and B0
// are not even needed) and smaller solver algebra. The other models (known |m| or |B0|, robust losses)
// run LM on all parameters. Robust losses use the exact Jacobian of the rescaled residual
// sqrt(rho(s)/s) r, so TinySolver minimises the robust cost itself.
//
// Unobservable ("blind") coordinates: a rotation of the magnet about its own dipole axis, and a rotation
// of the array about B0, change no reading. They are not parameters and are never reported.
//
// Limits: the point dipole errs at ranges comparable to the magnet size (see magnets); a fit started far from
// the truth can fall into a mirror minimum (a cold start must search, see the tracker); with fewer
// valid field components than parameters the fit refuses (kInvalidInput). Real-time: fit() never
// throws, and for the paper's 9, 8 and 7 parameter models and two free dipoles (15) it runs on
// fixed-size matrices and never allocates; other models use a dynamic-size solver that allocates a few
// small vectors per iteration.
#pragma once

#include "magtrack/defaults.hpp"
#include "magtrack/export.hpp"
#include "magtrack/types.hpp"

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "magtrack/dipole_model.hpp"
#include "magtrack/field_frame.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/magnet_model.hpp"

namespace magtrack {

inline constexpr int kMaxDipoles = 4;
inline constexpr int kMaxFitParameters = 6 * kMaxDipoles + 3;

enum class MomentModel : std::uint8_t {
  kFree,           // 3 parameters per dipole
  kKnownMagnitude  // |m| = DipoleFitOptions::moment_magnitude, 2 parameters (direction)
};

enum class BackgroundModel : std::uint8_t {
  kFree,            // 3 parameters
  kKnownMagnitude,  // |B0| = background_magnitude, 2 parameters (direction)
  kFixed            // B0 = background_vector, 0 parameters
};


struct MAGTRACK_EXPORT DipoleFitOptions {
  int num_dipoles = 1;
  MomentModel moment_model = MomentModel::kFree;
  double moment_magnitude = 0.0;  // A m^2, for kKnownMagnitude (all dipoles)
  BackgroundModel background_model = BackgroundModel::kFree;
  double background_magnitude = 0.0;                               // T, for kKnownMagnitude
  Eigen::Vector3d background_vector = Eigen::Vector3d::Zero();     // T, for kFixed

  double noise_sigma = defaults::kNoiseSigma;  // T per axis, every sensor (the synthetic default)
  std::vector<double> sensor_noise_sigma;  // T per axis per sensor; empty: noise_sigma for all
  std::vector<double> sensor_weight;       // extra weight per sensor (>= 0); empty: all 1
  std::vector<int> excluded_sensor_ids;    // sensors never used

  // The field model of each magnet (magnet_model.hpp): empty, all point dipoles; one entry, every
  // magnet; else one per magnet. A finite magnet (the cylinder) runs Levenberg-Marquardt on all
  // parameters (its field is not linear in the moment's direction) with the closed-form Jacobian; a pose
  // that puts a sensor inside a magnet is kDiverged.
  std::vector<MagnetModel> magnets;

  RobustLoss loss = RobustLoss::kNone;
  double loss_scale = 3.0;  // where the robust loss departs from quadratic, in units of sigma

  int max_iterations = 50;
  // Stop when a step changes the chi-square by less than this (for the one-magnet fit: when the
  // Gauss-Newton model, confirmed by the last step, predicts that for the next step, which is then taken
  // without evaluating it: chi2 is then the model's, residual_rms and the covariance those before it).
  // LM converges quadratically here, so the step that changes chi2 by 1e-2 (a move of 0.1 sigma) lands
  // within ~1e-4 sigma of the minimum.
  double function_tolerance = 1e-2;
  double parameter_tolerance = 1e-8;  // relative step size (TinySolver's test)
  double gradient_tolerance = 1e-12;  // max norm of the scaled gradient
  double min_sensor_distance = 0.5e-3;  // m: a dipole nearer than this to any sensor means divergence
  double max_distance = 1.0;            // m from the array origin: beyond, divergence

  bool compute_covariance = true;

  // True when the options are usable with an array of `sensors` sensors; otherwise *error says why.
  bool IsValid(std::size_t sensors, std::string* error = nullptr) const;
  int num_parameters() const;
};


// What the fit starts from (and, as DipoleFitResult::state(), what it found).
struct MAGTRACK_EXPORT DipoleState {
  int num_dipoles = 1;
  std::array<Dipole, kMaxDipoles> dipoles{};
  Eigen::Vector3d background = Eigen::Vector3d::Zero();  // T
};

struct MAGTRACK_EXPORT DipoleEstimate {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // m
  Eigen::Vector3d moment = Eigen::Vector3d::Zero();    // A m^2
  double moment_magnitude = 0.0;                       // A m^2
  Eigen::Vector3d direction = Eigen::Vector3d::UnitZ();  // unit vector along m
  double polar = 0.0;    // rad, angle of m from +z
  double azimuth = 0.0;  // rad, angle of m's xy projection from +x
  // 1-sigma uncertainties from the covariance (NaN when not computed or singular).
  Eigen::Vector3d sigma_position = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d sigma_moment = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double sigma_moment_magnitude = std::numeric_limits<double>::quiet_NaN();
};

struct MAGTRACK_EXPORT DipoleFitResult {
  FitTermination termination = FitTermination::kInvalidInput;
  int num_dipoles = 0;
  std::array<DipoleEstimate, kMaxDipoles> dipoles{};
  Eigen::Vector3d background = Eigen::Vector3d::Zero();  // T
  Eigen::Vector3d sigma_background = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double sigma_background_magnitude = std::numeric_limits<double>::quiet_NaN();

  double residual_rms = 0.0;    // T, RMS over the valid field components (unweighted)
  double chi2 = 0.0;            // sum of squared whitened residuals (plain, not robust)
  int num_residuals = 0;        // valid field components used
  int num_parameters = 0;
  int dof = 0;                  // num_residuals - num_parameters
  double chi2_per_dof = 0.0;
  int iterations = 0;
  // chi2 at the start (with variable projection: at the initial positions with their best moments and B0).
  double initial_chi2 = 0.0;

  // Covariance of the SI parameters in the order of `parameter_names()`:
  // per dipole x y z [m], mx my mz [A m^2]; then B0 x y z [T] (moment and B0 always as 3-vectors; with
  // a known magnitude the covariance has rank 2 in that block).
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFitParameters, kMaxFitParameters> covariance;

  bool ok() const { return termination == FitTermination::kConverged; }
  DipoleState state() const;
  // One paragraph in plain words: what was found, how well, why the solver stopped.
  std::string summary() const;
};

class MAGTRACK_EXPORT DipoleFit {
 public:
  // Throws magtrack::Error when options.IsValid() fails or the array is invalid.
  DipoleFit(SensorArray array, DipoleFitOptions options);
  ~DipoleFit();
  DipoleFit(DipoleFit&&) noexcept;
  DipoleFit& operator=(DipoleFit&&) noexcept;

  // Fits `frame` (frame.size() == array size) starting from `initial`. Writes *result, returns
  // result->ok(). No allocation, no throw.
  bool fit(const FieldFrame& frame, const DipoleState& initial, DipoleFitResult* result) noexcept;

  // Cramer-Rao lower bound at `truth`: the covariance F^-1, F = J^T S^-1 J evaluated at the truth with
  // the options' noise model S, over the sensors with valid[k] != 0 (all when `valid` is empty). Fills
  // bound->covariance and the sigma_* fields (bound->dipoles hold the truth). Returns false when F is
  // singular (an unobservable configuration) or the input is invalid.
  bool cramer_rao_bound(const DipoleState& truth, DipoleFitResult* bound, const std::vector<std::uint8_t>& valid = {});

  // The model field (T, array frame) of `state` at every sensor of the array (options' magnet models).
  void predict(const DipoleState& state, FieldFrame* frame) const;

  const SensorArray& array() const;
  const DipoleFitOptions& options() const;

 private:
  struct MAGTRACK_HIDDEN Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace magtrack
