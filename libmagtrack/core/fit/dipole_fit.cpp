// DipoleFit: options, results, the per-frame driver and the covariance in SI units. The solvers are in
// dipole_fit_lm.cpp (all parameters), dipole_fit_varpro.cpp (variable projection) and
// dipole_fit_single.cpp (variable projection for one dipole, the paper's fit).
#include "dipole_fit_internal.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>

#include "magtrack/error.hpp"

namespace magtrack {
namespace {

using namespace fit_detail;

std::unique_ptr<SolverBase> make_solver(const Problem* p, const DipoleFitOptions& o) {
  // Free moments, free or fixed background, plain least squares: variable projection, all fixed-size.
  if (!p->moment_on_sphere && p->background_model != BackgroundModel::kKnownMagnitude && p->loss == RobustLoss::kNone &&
      !p->any_finite)
    return p->num_dipoles == 1 ? make_single_dipole_solver(p, o) : make_varpro_solver(p, o);
  return make_full_solver(p, o);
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
  if (magnets.size() > 1 && magnets.size() != static_cast<std::size_t>(num_dipoles))
    return fail(fmt::format("magnets has {} entries for {} dipoles (give none, one, or one per dipole)", magnets.size(),
                            num_dipoles));
  for (const MagnetModel& m : magnets) {
    std::string why;
    if (!m.IsValid(&why)) return fail("magnets: " + why);
  }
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
    for (int j = 0; j < p.num_dipoles; ++j) {
      const MagnetModel& m = magnet(j);
      const auto ju = static_cast<std::size_t>(j);
      p.finite[ju] = m.finite();
      p.radius_mm[ju] = 0.5 * m.diameter * kLengthScale;
      p.half_height_mm[ju] = 0.5 * m.height * kLengthScale;
      p.any_finite = p.any_finite || m.finite();
    }
    solver = make_solver(&problem, options);
  }

  bool fit(const FieldFrame& frame, const DipoleState& initial, DipoleFitResult* out);
  // Magnet j's model (a point dipole when none is given).
  const MagnetModel& magnet(int j) const {
    static const MagnetModel kDipole{};
    if (options.magnets.empty() || (options.magnets.size() > 1 && j >= static_cast<int>(options.magnets.size())))
      return kDipole;
    return options.magnets.size() == 1 ? options.magnets.front() : options.magnets[static_cast<std::size_t>(j)];
  }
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
    // The scaled and SI parameters differ by a unit factor per 3-vector: scale the 3x3 blocks.
    const int blocks = 2 * p.num_dipoles + 1;
    const auto unit = [&](int b) { return b == blocks - 1 ? 1.0 / kFieldScale : b % 2 == 0 ? 1.0 / kLengthScale : 1.0 / kMomentScale; };
    for (int bc = 0; bc < blocks; ++bc)
      for (int br = 0; br < blocks; ++br)
        res.covariance.block<3, 3>(3 * br, 3 * bc) = inverse.block<3, 3>(3 * br, 3 * bc) * (unit(br) * unit(bc));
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
    const MagnetModel& model = magnet(j);
    for (const auto& sensor : array.sensors) {
      if ((sensor.position - e.position).squaredNorm() < min_d2) valid_region = false;
      if (model.shape != MagnetModel::Shape::kPointDipole && model.contains(sensor.position - e.position, e.direction))
        valid_region = false;
    }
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

bool DipoleFit::fit(const FieldFrame& frame, const DipoleState& initial, DipoleFitResult* result) noexcept {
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
      b += magnet_field(array().sensors[k].position, state.dipoles[static_cast<std::size_t>(j)], impl_->magnet(j));
    frame->field.col(static_cast<Eigen::Index>(k)) = b;
  }
}

const SensorArray& DipoleFit::array() const { return impl_->array; }
const DipoleFitOptions& DipoleFit::options() const { return impl_->options; }

}  // namespace magtrack
