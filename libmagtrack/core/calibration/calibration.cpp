// Sensor-array calibration (calibration.hpp, docs/calibration.md): the set, the options, and calibrate():
// input checks, the closed-form starts (calibration_closed_form.cpp), the Ceres refinements
// (calibration_solve.cpp), quality figures and gates, self-consistency (Eq. 4). apply() is in
// calibration_apply.cpp, the texts, checks and consistency() in calibration_report.cpp.
#include "magtrack/calibration.hpp"

#include <fmt/format.h>

#include <Eigen/Core>
#include <Eigen/LU>
#include <Eigen/SVD>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdlib>
#include <numbers>

#include "calibration/calibration_internal.hpp"
#include "calibration/calibration_precision.hpp"
#include "calibration/calibration_solve.hpp"
#include "magtrack/error.hpp"
#include "magtrack/version.hpp"

namespace magtrack {

using calibration_detail::algebraic_ellipsoid;
using calibration_detail::consistency_core;
using calibration_detail::count_saturated;
using calibration_detail::EllipsoidStart;
using calibration_detail::euler_zyx_deg;
using calibration_detail::fit_condition;
using calibration_detail::kabsch;
using calibration_detail::kMinFitReadings;
using calibration_detail::Matrix9d;
using calibration_detail::kRadToDeg;
using calibration_detail::kSaturationFraction;
using calibration_detail::RefineResult;
using calibration_detail::sphere_coverage;

void CalibrationSet::add(std::span<const std::int16_t> reading, std::span<const std::uint8_t> saturation) {
  if (num_sensors == 0 || reading.size() != 3 * num_sensors)
    throw Error(fmt::format("CalibrationSet::add: expected {} counts (3 per sensor), got {}", 3 * num_sensors,
                            reading.size()));
  if (!saturation.empty() && saturation.size() != num_sensors)
    throw Error(fmt::format("CalibrationSet::add: expected {} saturation flags, got {}", num_sensors, saturation.size()));
  if (saturation.empty() && !saturated.empty()) saturated.resize(saturated.size() + num_sensors, 0);
  if (!saturation.empty()) {
    saturated.resize(readings() * num_sensors, 0);
    saturated.insert(saturated.end(), saturation.begin(), saturation.end());
  }
  counts.insert(counts.end(), reading.begin(), reading.end());
}

bool CalibrationSet::is_saturated(std::size_t reading, std::size_t sensor) const {
  if (!saturated.empty() && saturated[reading * num_sensors + sensor] != 0) return true;
  const double limit = kSaturationFraction * full_scale_ut * lsb_per_ut;
  for (std::size_t i = 0; i < 3; ++i)
    if (count_saturated(count(reading, sensor, i), limit)) return true;
  return false;
}

bool CalibrationOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& m) {
    if (error) *error = "CalibrationOptions: " + m;
    return false;
  };
  if (!(std::isnan(field_magnitude_ut) || (std::isfinite(field_magnitude_ut) && field_magnitude_ut > 0.0)))
    return fail("field_magnitude_ut must be > 0 uT, or NaN for an arbitrary scale");
  if (!(std::isfinite(loss_scale_ut) && loss_scale_ut > 0.0)) return fail("loss_scale_ut must be > 0");
  if (max_iterations < 1) return fail("max_iterations must be >= 1");
  if (min_samples < kMinFitReadings) return fail("min_samples must be >= 10 (9 parameters per sensor)");
  if (coverage_bands < 1 || coverage_bands > 100) return fail("coverage_bands must be in 1..100");
  if (!(min_coverage >= 0.0 && min_coverage <= 1.0)) return fail("min_coverage must be in [0, 1]");
  const double positives[] = {max_residual_ut, max_alignment_residual_ut, max_condition, max_offset_ut,
                              max_gain_deviation, max_non_orthogonality_deg, consistency_alert_ut,
                              max_mounting_deg};
  for (const double p : positives)
    if (!(std::isfinite(p) && p > 0.0)) return fail("every max_* bound and consistency_alert_ut must be > 0");
  if (!(std::isfinite(consistency_alert_factor) && consistency_alert_factor >= 0.0))
    return fail("consistency_alert_factor must be >= 0");
  for (const double p : {max_sigma_offset_ut, max_sigma_gain, max_sigma_angle_deg})
    if (!(std::isfinite(p) && p > 0.0)) return fail("every max_sigma_* bound must be > 0");
  if (precision_readings < kMinFitReadings) return fail("precision_readings must be >= 10");
  for (std::size_t k = 0; k < nominal_orientations.size(); ++k) {
    const Eigen::Matrix3d& r = nominal_orientations[k];
    if (!r.allFinite() || (r.transpose() * r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > 1e-6 ||
        r.determinant() <= 0.0)
      return fail(fmt::format("nominal_orientations[{}] is not a rotation", k));
  }
  return true;
}

namespace {

// The set and the options fit together; else magtrack::Error saying what is wrong.
void check_calibration_input(const CalibrationSet& set, const CalibrationOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw Error(error);
  const std::size_t kk = set.num_sensors;
  if (kk == 0) throw Error("calibration set: no sensors (K = 0)");
  if (kk > 64) throw Error(fmt::format("calibration set: {} sensors, at most 64 supported", kk));
  if (set.counts.size() % (3 * kk) != 0)
    throw Error(fmt::format("calibration set: {} counts is not a whole number of readings of {} sensors x 3 axes",
                            set.counts.size(), kk));
  const std::size_t nn = set.readings();
  if (!set.saturated.empty() && set.saturated.size() != nn * kk)
    throw Error(fmt::format("calibration set: {} saturation flags, expected {} (K per reading)", set.saturated.size(),
                            nn * kk));
  if (!(std::isfinite(set.lsb_per_ut) && set.lsb_per_ut > 0.0))
    throw Error("calibration set: lsb_per_ut must be a positive number (the range's sensitivity, LSB/uT)");
  if (!(std::isfinite(set.full_scale_ut) && set.full_scale_ut > 0.0))
    throw Error("calibration set: full_scale_ut must be a positive number (uT)");
  if (nn < kMinFitReadings)
    throw Error(fmt::format("calibration set: {} readings, fewer than the 10 needed (each sensor's ellipsoid has 9 "
                            "parameters; hundreds are advisable)",
                            nn));
  bool all_same = true;
  for (std::size_t i = 3 * kk; i < set.counts.size() && all_same; ++i)
    all_same = set.counts[i] == set.counts[i % (3 * kk)];
  if (all_same)
    throw Error(fmt::format("calibration set: all {} readings are identical: the array was not turned, or the "
                            "data are not sensor readings",
                            nn));
  if (!options.nominal_orientations.empty() && options.nominal_orientations.size() != kk)
    throw Error(fmt::format("CalibrationOptions: nominal_orientations has {} entries for {} sensors",
                            options.nominal_orientations.size(), kk));
}

// The sensors' slot ids: the options', else the set's, else 0..K-1; duplicates and bad slots refused.
std::vector<int> calibration_ids(const CalibrationSet& set, const CalibrationOptions& options) {
  const std::size_t kk = set.num_sensors;
  const auto check_ids = [kk](const std::vector<int>& ids, const char* what) {
    if (ids.empty()) return;
    if (ids.size() != kk) throw Error(fmt::format("{}: {} ids for {} sensors", what, ids.size(), kk));
    for (std::size_t k = 0; k < kk; ++k) {
      if (ids[k] < 0 || ids[k] > 63)
        throw Error(fmt::format("{}: ids[{}] = {} is no sensor slot (0..63)", what, k, ids[k]));
      for (std::size_t j = 0; j < k; ++j)
        if (ids[j] == ids[k]) throw Error(fmt::format("{}: ids[{}] and ids[{}] are both {}", what, j, k, ids[k]));
    }
  };
  check_ids(set.ids, "calibration set");
  check_ids(options.sensor_ids, "CalibrationOptions::sensor_ids");
  if (!set.ids.empty() && !options.sensor_ids.empty() && set.ids != options.sensor_ids)
    throw Error("CalibrationOptions::sensor_ids differ from the calibration set's ids");
  const std::vector<int>& given = !options.sensor_ids.empty() ? options.sensor_ids : set.ids;
  std::vector<int> ids(kk);
  for (std::size_t k = 0; k < kk; ++k) ids[k] = given.empty() ? static_cast<int>(k) : given[k];
  return ids;
}

// What every stage works on: each sensor's unsaturated readings, which readings those are, its
// ellipsoid's closed-form start, whether it is still in the fit, and its T in uT per count.
struct CalibrationWork {
  std::size_t kk = 0, nn = 0;
  std::vector<Eigen::Matrix3Xd> raw;
  std::vector<std::vector<std::uint8_t>> use;
  std::vector<EllipsoidStart> start;
  std::vector<std::uint8_t> fitted;
  std::vector<Eigen::Matrix3d> t_ut;
  std::vector<Matrix9d> cov;             // Stage-1 covariance of (O, lower T), when has_cov
  std::vector<std::uint8_t> has_cov;
};

CalibrationWork unsaturated_readings(const CalibrationSet& set, Calibration& cal) {
  CalibrationWork w;
  w.kk = set.num_sensors;
  w.nn = set.readings();
  w.raw.resize(w.kk);
  w.use.assign(w.kk, std::vector<std::uint8_t>(w.nn, 0));
  w.start.resize(w.kk);
  w.fitted.assign(w.kk, 0);
  w.t_ut.assign(w.kk, Eigen::Matrix3d::Identity());
  w.cov.assign(w.kk, Matrix9d::Zero());
  w.has_cov.assign(w.kk, 0);
  for (std::size_t k = 0; k < w.kk; ++k) {
    std::size_t m = 0;
    for (std::size_t n = 0; n < w.nn; ++n) {
      w.use[k][n] = set.is_saturated(n, k) ? 0 : 1;
      m += w.use[k][n];
    }
    w.raw[k].resize(3, static_cast<Eigen::Index>(m));
    Eigen::Index c = 0;
    for (std::size_t n = 0; n < w.nn; ++n) {
      if (!w.use[k][n]) continue;
      w.raw[k].col(c++) = Eigen::Vector3d(set.count(n, k, 0), set.count(n, k, 1), set.count(n, k, 2));
    }
    cal.sensors[k].samples = m;
    cal.sensors[k].saturated = w.nn - m;
  }
  return w;
}

// Stage 1a: the closed-form (algebraic) ellipsoid of every sensor with enough readings.
void closed_form_starts(const CalibrationOptions& options, CalibrationWork& w, Calibration& cal) {
  for (std::size_t k = 0; k < w.kk; ++k) {
    SensorCalibration& s = cal.sensors[k];
    if (s.samples < kMinFitReadings) {
      s.reasons.push_back(fmt::format("too few unsaturated readings ({} of {}; at least {} needed)", s.samples, w.nn,
                                      options.min_samples));
      continue;
    }
    w.start[k] = algebraic_ellipsoid(w.raw[k]);
    if (!w.start[k].ok) {
      s.reasons.push_back(w.start[k].why);
      continue;
    }
    w.fitted[k] = 1;
  }
}

// B0: given, or arbitrary (the geometric-mean radius at nominal sensitivity, averaged over sensors).
void choose_field_magnitude(const CalibrationSet& set, const CalibrationOptions& options, const CalibrationWork& w,
                            Calibration& cal) {
  if (!std::isnan(options.field_magnitude_ut)) {
    cal.field_magnitude_ut = options.field_magnitude_ut;
    cal.field_magnitude_given = true;
    return;
  }
  double sum = 0.0;
  std::size_t m = 0;
  for (std::size_t k = 0; k < w.kk; ++k) {
    if (!w.fitted[k]) continue;
    sum += 1.0 / (std::cbrt(w.start[k].unit_t.determinant()) * set.lsb_per_ut);
    ++m;
  }
  cal.field_magnitude_ut = m > 0 ? sum / static_cast<double>(m) : 1.0;
  cal.field_magnitude_given = false;
}

// Steps done of calibrate()'s 2K - 1 (K ellipsoids, K - 1 rotations), to the caller's progress callback.
void report_progress(const CalibrationOptions& options, std::size_t done, std::size_t k_count, int stage) {
  if (!options.progress) return;
  CalibrationProgress p;
  p.done = done;
  p.total = k_count > 0 ? 2 * k_count - 1 : 0;
  p.stage = stage;
  options.progress(p);
}

// Stage 1b: Ceres refinement of each ellipsoid (Eq. 1) and the sensor's figures.
void refine_ellipsoids(const CalibrationSet& set, const CalibrationOptions& options, CalibrationWork& w,
                       Calibration& cal) {
  const double b0 = cal.field_magnitude_ut;
  for (std::size_t k = 0; k < w.kk; ++k) {
    if (k > 0) report_progress(options, k, w.kk, 1);
    if (!w.fitted[k]) continue;
    SensorCalibration& s = cal.sensors[k];
    Eigen::Vector3d o = w.start[k].offset;
    Eigen::Matrix3d t = w.start[k].unit_t * b0;
    const RefineResult r = calibration_detail::refine_ellipsoid(w.raw[k], b0, options.residual, options.loss,
                                                                options.loss_scale_ut, options.max_iterations, o, t);
    s.iterations += r.iterations;
    for (Eigen::Index i = 0; i < 3; ++i)
      if (t(i, i) < 0.0) t.row(i) *= -1.0;  // same |T (V - O)|; the positive-diagonal representative
    if (!o.allFinite() || !t.allFinite() || !(t.diagonal().minCoeff() > 0.0)) {
      s.reasons.push_back("the ellipsoid fit did not converge to a usable result");
      w.fitted[k] = 0;
      continue;
    }
    if (!r.converged) s.reasons.push_back("the ellipsoid fit did not converge within max_iterations");
    w.t_ut[k] = t;
    s.offset = o;
    s.T = t * 1e-6;
    const Eigen::Matrix3d inv = t.inverse();  // counts per uT
    for (Eigen::Index i = 0; i < 3; ++i) s.gain(i) = inv.row(i).norm() / set.lsb_per_ut;
    const Eigen::Matrix3d dirs = inv.rowwise().normalized();
    s.non_orthogonality_deg = Eigen::Vector3d(std::asin(dirs(1, 0)), std::asin(dirs(2, 0)), std::asin(dirs(2, 1))) *
                              kRadToDeg;
    s.offset_ut = t * o;
    const Eigen::Matrix3Xd b = t * (w.raw[k].colwise() - o);
    s.residual_rms_ut = std::sqrt((b.colwise().norm().array() - b0).square().sum() / static_cast<double>(b.cols()));
    s.coverage = sphere_coverage(b, options.coverage_bands);
    s.condition = fit_condition(w.raw[k], o, t);
    if (calibration_detail::ellipsoid_covariance(w.raw[k], o, t, b0, options.loss, options.loss_scale_ut,
                                                 w.cov[k])) {
      w.has_cov[k] = 1;
      const calibration_detail::DerivedSigmas d = calibration_detail::derived_sigmas(o, t, set.lsb_per_ut, w.cov[k]);
      s.sigma_offset_ut = d.offset_ut;
      s.sigma_gain = d.gain;
      s.sigma_non_orthogonality_deg = d.non_orthogonality_deg;
    }
    if (k == 0) s.sigma_rotation_deg.setZero();
  }
  report_progress(options, w.kk, w.kk, 1);
}

// Sensor k's rotation onto sensor 0 (Kabsch, then Ceres), its mounting check and its sigmas.
void align_one_onto_reference(const CalibrationSet& set, const CalibrationOptions& options, const CalibrationWork& w,
                              std::size_t k, Calibration& cal) {
  SensorCalibration& s = cal.sensors[k];
  Eigen::Index m = 0;
  for (std::size_t n = 0; n < w.nn; ++n) m += (w.use[0][n] && w.use[k][n]) ? 1 : 0;
  if (m < 3) {
    s.reasons.push_back("too few readings shared with sensor 0 to align it");
    return;
  }
  Eigen::Matrix3Xd bref(3, m), bk(3, m), raw0(3, m), rawk(3, m);
  Eigen::Index c = 0;
  for (std::size_t n = 0; n < w.nn; ++n) {
    if (!(w.use[0][n] && w.use[k][n])) continue;
    raw0.col(c) = Eigen::Vector3d(set.count(n, 0, 0), set.count(n, 0, 1), set.count(n, 0, 2));
    rawk.col(c) = Eigen::Vector3d(set.count(n, k, 0), set.count(n, k, 1), set.count(n, k, 2));
    bref.col(c) = w.t_ut[0] * (raw0.col(c) - cal.sensors[0].offset);
    bk.col(c) = w.t_ut[k] * (rawk.col(c) - s.offset);
    ++c;
  }
  const Eigen::Matrix3d h = bref * bk.transpose();
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(h);
  if (!(svd.singularValues()(1) > 1e-6 * svd.singularValues()(0)))
    s.reasons.push_back("the field directions seen do not determine its rotation (the array turned too little)");
  Eigen::Matrix3d rot = kabsch(h);
  if (options.refine_alignment) {
    const RefineResult r = calibration_detail::refine_rotation(bref, bk, options.loss, options.loss_scale_ut,
                                                               options.max_iterations, rot);
    s.iterations += r.iterations;
  }
  s.R = rot;
  s.euler_deg = euler_zyx_deg(rot);
  if (!options.nominal_orientations.empty()) {
    const Eigen::Matrix3d nominal = options.nominal_orientations[0].transpose() * options.nominal_orientations[k];
    const double cosine = std::clamp(((nominal.transpose() * rot).trace() - 1.0) * 0.5, -1.0, 1.0);
    s.mounting_deg = std::acos(cosine) * kRadToDeg;
  }
  s.alignment_rms_ut = std::sqrt((bref - rot * bk).colwise().squaredNorm().sum() / static_cast<double>(m));
  if (w.has_cov[0] && w.has_cov[k])
    s.sigma_rotation_deg = calibration_detail::rotation_sigmas_deg(raw0, rawk, cal.sensors[0].offset, w.t_ut[0],
                                                                   w.cov[0], s.offset, w.t_ut[k], w.cov[k], rot,
                                                                   options.loss, options.loss_scale_ut);
}

// Stage 2 (Eq. 3): each sensor's rotation onto sensor 0 from the readings both have.
void align_onto_reference(const CalibrationSet& set, const CalibrationOptions& options, const CalibrationWork& w,
                          Calibration& cal) {
  if (w.fitted[0])
    for (std::size_t k = 1; k < w.kk; ++k) {
      if (k > 1) report_progress(options, w.kk + k - 1, w.kk, 2);
      if (w.fitted[k]) align_one_onto_reference(set, options, w, k, cal);
    }
  if (w.kk > 1) report_progress(options, 2 * w.kk - 1, w.kk, 2);
}

// The field directions sensor k saw, in the output frame (unit vectors, its unsaturated readings).
Eigen::Matrix3Xd output_directions(const CalibrationWork& w, const Calibration& cal, std::size_t k) {
  const Eigen::Matrix3d m = cal.reference_orientation * cal.sensors[k].R * w.t_ut[k];
  Eigen::Matrix3Xd u = m * (w.raw[k].colwise() - cal.sensors[k].offset);
  for (Eigen::Index c = 0; c < u.cols(); ++c) {
    const double n = u.col(c).norm();
    if (n > 0.0) u.col(c) /= n;
  }
  return u;
}

// Coverage advice from the reference sensor's directions (every sensor sees the same attitudes; the
// first fitted one stands in when sensor 0 was not fitted).
void coverage_advice(const CalibrationOptions& options, const CalibrationWork& w, Calibration& cal) {
  for (std::size_t k = 0; k < w.kk; ++k) {
    if (!w.fitted[k]) continue;
    const std::string frame = options.nominal_orientations.empty() ? "sensor 0's" : "the board's";
    const std::vector<std::string> missing = calibration_detail::missing_attitudes(output_directions(w, cal, k), frame);
    for (const auto& line : missing) cal.guidance.push_back(line);
    if (!missing.empty())
      cal.guidance.emplace_back("(up and down as in a downward field, the earth's north of the equator; south of it, "
                                "read up for down)");
    return;
  }
}

// Consistency (Eq. 4) on the calibration set itself, over the fitted sensors.
void self_consistency(const CalibrationSet& set, const CalibrationOptions& options, const CalibrationWork& w,
                      Calibration& cal) {
  std::vector<Eigen::Matrix3Xd> fields(w.kk, Eigen::Matrix3Xd::Zero(3, static_cast<Eigen::Index>(w.nn)));
  std::vector<std::uint8_t> valid(w.nn * w.kk, 0);
  for (std::size_t k = 0; k < w.kk; ++k) {
    if (!w.fitted[k] || !w.fitted[0]) continue;
    const Eigen::Matrix3d m = cal.sensors[k].R * w.t_ut[k];
    for (std::size_t n = 0; n < w.nn; ++n) {
      if (!w.use[k][n]) continue;
      const Eigen::Vector3d v(set.count(n, k, 0), set.count(n, k, 1), set.count(n, k, 2));
      fields[k].col(static_cast<Eigen::Index>(n)) = m * (v - cal.sensors[k].offset);
      valid[n * w.kk + k] = 1;
    }
  }
  ConsistencyReport rep;
  consistency_core(fields, valid, w.nn, options, rep);
  for (std::size_t k = 0; k < w.kk; ++k) {
    cal.sensors[k].consistency = rep.e[k];
    cal.sensors[k].consistency_alert = rep.alert[k] != 0;
  }
  cal.consistency_threshold_ut = rep.threshold_ut;
}

// The quality gates of one fitted sensor: a reason for each figure out of its bound.
void gate_sensor(std::size_t k, const CalibrationOptions& options, bool field_given, SensorCalibration& s) {
  if (s.samples < options.min_samples)
    s.reasons.push_back(fmt::format("too few unsaturated readings ({}; at least {})", s.samples, options.min_samples));
  if (s.coverage < options.min_coverage)
    s.reasons.push_back(fmt::format("poor coverage: the field visited {:.0f} % of the sphere's cells (at least "
                                    "{:.0f} %): turn the array in every direction",
                                    100 * s.coverage, 100 * options.min_coverage));
  if (!(s.condition <= options.max_condition))
    s.reasons.push_back(fmt::format("ill-conditioned fit (condition {:.3g} > {:.3g}): turn the array in every "
                                    "direction",
                                    s.condition, options.max_condition));
  if (!(s.residual_rms_ut <= options.max_residual_ut))
    s.reasons.push_back(fmt::format("residual {:.2f} uT rms above {:.2f} uT: the field was not homogeneous, or "
                                    "the sensor is faulty",
                                    s.residual_rms_ut, options.max_residual_ut));
  if (k > 0 && !(s.alignment_rms_ut <= options.max_alignment_residual_ut))
    s.reasons.push_back(fmt::format("alignment residual {:.2f} uT rms above {:.2f} uT", s.alignment_rms_ut,
                                    options.max_alignment_residual_ut));
  if (!(s.offset_ut.norm() <= options.max_offset_ut))
    s.reasons.push_back(fmt::format("offset {:.1f} uT out of bounds (at most {:.1f} uT)", s.offset_ut.norm(),
                                    options.max_offset_ut));
  if (!((s.gain.array() - 1.0).abs().maxCoeff() <= options.max_gain_deviation))
    s.reasons.push_back(fmt::format("gain ({:.3f}, {:.3f}, {:.3f}) out of bounds (1 +- {:.2f}){}", s.gain(0), s.gain(1),
                                    s.gain(2), options.max_gain_deviation,
                                    field_given ? "" : "; is lsb_per_ut the range used?"));
  if (!(s.non_orthogonality_deg.cwiseAbs().maxCoeff() <= options.max_non_orthogonality_deg))
    s.reasons.push_back(fmt::format("non-orthogonality {:.2f} deg out of bounds (at most {:.2f} deg)",
                                    s.non_orthogonality_deg.cwiseAbs().maxCoeff(), options.max_non_orthogonality_deg));
  if (k > 0 && !options.nominal_orientations.empty() && !(s.mounting_deg <= options.max_mounting_deg))
    s.reasons.push_back(fmt::format("turned {:.1f} deg away from its nominal orientation (at most {:.1f} deg): "
                                    "mounted the wrong way, or the geometry is wrong",
                                    s.mounting_deg, options.max_mounting_deg));
  if (s.consistency_alert)
    s.reasons.push_back(fmt::format("inconsistent with the other sensors (E_k = {:.3g} uT^2)", s.consistency * 1e12));
}

// The precision gate of one fitted sensor: the sigmas scaled to options.precision_readings readings
// against their bounds; each excess in plain words.
std::vector<std::string> precision_excesses(std::size_t k, const CalibrationOptions& options, const SensorCalibration& s) {
  std::vector<std::string> out;
  const double scale = std::sqrt(static_cast<double>(s.samples) / static_cast<double>(options.precision_readings));
  const auto at_n = [&](double sigma) { return sigma * scale; };
  const std::string n_words = fmt::format("at {} readings", options.precision_readings);
  const char* why = "the attitudes do not cover every direction evenly, or the readings are noisy";
  const double off = s.sigma_offset_ut.maxCoeff(), gain = s.sigma_gain.maxCoeff();
  const double non = s.sigma_non_orthogonality_deg.maxCoeff();
  if (!std::isfinite(off) || !std::isfinite(gain) || !std::isfinite(non)) {
    out.emplace_back("its parameters are not determined (singular normal equations): turn the array in every direction");
    return out;
  }
  if (at_n(off) > options.max_sigma_offset_ut)
    out.push_back(fmt::format("offset poorly determined: sigma {:.0f} nT ({:.0f} nT {}, at most {:.0f} nT): {}", 1e3 * off,
                              1e3 * at_n(off), n_words, 1e3 * options.max_sigma_offset_ut, why));
  if (at_n(gain) > options.max_sigma_gain)
    out.push_back(fmt::format("gain poorly determined: sigma {:.3f} % ({:.3f} % {}, at most {:.3f} %): {}", 100 * gain,
                              100 * at_n(gain), n_words, 100 * options.max_sigma_gain, why));
  if (at_n(non) > options.max_sigma_angle_deg)
    out.push_back(fmt::format("non-orthogonality poorly determined: sigma {:.3f} deg ({:.3f} deg {}, at most {:.3f} "
                              "deg): {}",
                              non, at_n(non), n_words, options.max_sigma_angle_deg, why));
  const double rot = s.sigma_rotation_deg.maxCoeff();
  if (k > 0 && std::isfinite(rot) && at_n(rot) > options.max_sigma_angle_deg)
    out.push_back(fmt::format("rotation onto sensor 0 poorly determined: sigma {:.3f} deg ({:.3f} deg {}, at most "
                              "{:.3f} deg): {}",
                              rot, at_n(rot), n_words, options.max_sigma_angle_deg, why));
  return out;
}

// The verdicts: per sensor, then the whole (nothing is accepted without the reference sensor 0).
void apply_quality_gates(const CalibrationOptions& options, const CalibrationWork& w, Calibration& cal) {
  for (std::size_t k = 0; k < w.kk; ++k) {
    SensorCalibration& s = cal.sensors[k];
    if (w.fitted[k]) {
      gate_sensor(k, options, cal.field_magnitude_given, s);
      for (auto& e : precision_excesses(k, options, s)) {
        if (options.precision_gate)
          s.reasons.push_back(std::move(e));
        else
          cal.guidance.push_back(fmt::format("sensor {}: {} (accepted: the precision gate is off)", k, e));
      }
    }
    s.accepted = s.reasons.empty();
  }
  if (!cal.sensors[0].accepted) cal.reasons.emplace_back("sensor 0 (the reference every rotation refers to) is rejected");
  for (std::size_t k = 0; k < w.kk; ++k)
    for (const auto& r : cal.sensors[k].reasons) cal.reasons.push_back(fmt::format("sensor {}: {}", k, r));
  cal.accepted = cal.reasons.empty();
  if (!cal.sensors[0].accepted)
    for (auto& s : cal.sensors) s.accepted = false;  // no common frame without the reference
}

}  // namespace

Calibration calibrate(const CalibrationSet& set, const CalibrationOptions& options) {
  check_calibration_input(set, options);
  Calibration cal;
  if (!options.nominal_orientations.empty()) cal.reference_orientation = options.nominal_orientations[0];
  cal.sensors.resize(set.num_sensors);
  cal.ids = calibration_ids(set, options);
  cal.library_version = library_version();
  cal.lsb_per_ut = set.lsb_per_ut;
  cal.full_scale_ut = set.full_scale_ut;
  cal.temperature_c = set.temperature_c;
  cal.temperature_min_c = cal.temperature_max_c = set.temperature_c;
  cal.readings = set.readings();

  CalibrationWork work = unsaturated_readings(set, cal);
  closed_form_starts(options, work, cal);
  choose_field_magnitude(set, options, work, cal);
  refine_ellipsoids(set, options, work, cal);
  align_onto_reference(set, options, work, cal);
  coverage_advice(options, work, cal);
  self_consistency(set, options, work, cal);
  apply_quality_gates(options, work, cal);
  cal.summary = describe_calibration(cal);
  return cal;
}

}  // namespace magtrack
