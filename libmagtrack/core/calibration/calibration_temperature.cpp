// Temperature-compensated calibration (calibration.hpp, calibrate_over_temperature; docs/calibration.md,
// "Temperature compensation").
//
// Model (paper Section 3, Table 1: gains drift by ~0.023 %/degC, offsets by ~27 nT/degC): at temperature
// t = t_ref + dt, sensor k's raw counts are V = D(dt) T_ref^-1 (b + o_ref + d dt), D(dt) = diag(1 + g dt),
// so its gain on axis i is gain_i(t) = gain_i(t_ref) (1 + g_i dt) and its offset field (uT, sensor axes)
// offset_i(t) = offset_i(t_ref) + d_i dt, while the non-orthogonality and the rotation stay fixed. Each
// set is calibrated alone (calibrate()); g and d come from a weighted straight-line fit (weights 1 /
// sigma^2 of each set's figure) of gain and offset against dt; with more than two sets a chi^2 / dof above
// 1 inflates their standard errors. Limits: linear in temperature (the figures of two sets cannot tell
// a curve; the table shows chi^2 when there are more), the same field B0 for every set.
#include <fmt/format.h>

#include <Eigen/LU>
#include <Eigen/SVD>

#include <algorithm>
#include <cmath>
#include <numbers>

#include "magtrack/calibration.hpp"
#include "magtrack/error.hpp"

namespace magtrack {

namespace {

constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr double kMinSpanC = 2.0;

struct LineFit {
  double at_ref = 0.0, slope = 0.0, sigma_at_ref = 0.0, sigma_slope = 0.0;
};

// Weighted least-squares y = a + b x (x = dt), standard errors from the sigmas (inflated by chi^2 / dof > 1).
LineFit fit_line(const std::vector<double>& x, const std::vector<double>& y, const std::vector<double>& sigma) {
  double s = 0, sx = 0, sxx = 0, sy = 0, sxy = 0;
  for (std::size_t j = 0; j < x.size(); ++j) {
    const double w = 1.0 / (sigma[j] * sigma[j]);
    s += w;
    sx += w * x[j];
    sxx += w * x[j] * x[j];
    sy += w * y[j];
    sxy += w * x[j] * y[j];
  }
  const double det = s * sxx - sx * sx;
  LineFit f;
  f.slope = (s * sxy - sx * sy) / det;
  f.at_ref = (sxx * sy - sx * sxy) / det;
  double var_slope = s / det, var_ref = sxx / det;
  if (x.size() > 2) {
    double chi2 = 0.0;
    for (std::size_t j = 0; j < x.size(); ++j) {
      const double r = (y[j] - f.at_ref - f.slope * x[j]) / sigma[j];
      chi2 += r * r;
    }
    const double inflation = std::max(1.0, chi2 / static_cast<double>(x.size() - 2));
    var_slope *= inflation;
    var_ref *= inflation;
  }
  f.sigma_slope = std::sqrt(var_slope);
  f.sigma_at_ref = std::sqrt(var_ref);
  return f;
}

// The rotation nearest (Frobenius) to a weighted sum of rotations.
Eigen::Matrix3d project_rotation(const Eigen::Matrix3d& h) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d d(1.0, 1.0, (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0);
  return svd.matrixU() * d.asDiagonal() * svd.matrixV().transpose();
}

Eigen::Vector3d euler_zyx_deg(const Eigen::Matrix3d& r) {
  const double theta = std::asin(std::clamp(-r(2, 0), -1.0, 1.0));
  return Eigen::Vector3d(std::atan2(r(2, 1), r(2, 2)), theta, std::atan2(r(1, 0), r(0, 0))) * kRadToDeg;
}

void check_sets(std::span<const CalibrationSet> sets) {
  if (sets.empty()) throw Error("calibrate_over_temperature: no calibration sets");
  double lo = INFINITY, hi = -INFINITY;
  for (std::size_t j = 0; j < sets.size(); ++j) {
    const CalibrationSet& s = sets[j];
    if (!std::isfinite(s.temperature_c))
      throw Error(fmt::format("calibration set {}: its temperature is unknown (an image carries it; a CSV takes a "
                              "'# temperature_c: 35' line)",
                              j));
    if (s.num_sensors != sets[0].num_sensors || s.ids != sets[0].ids)
      throw Error(fmt::format("calibration set {}: other sensors than set 0 (not the same device?)", j));
    if (s.lsb_per_ut != sets[0].lsb_per_ut || s.full_scale_ut != sets[0].full_scale_ut)
      throw Error(fmt::format("calibration set {}: another range than set 0", j));
    lo = std::min(lo, s.temperature_c);
    hi = std::max(hi, s.temperature_c);
  }
  if (!(hi - lo >= kMinSpanC))
    throw Error(fmt::format("calibration sets: temperatures {:.1f} to {:.1f} C span less than {:.0f} C, too little to "
                            "measure a drift (take them at least 10 C apart)",
                            lo, hi, kMinSpanC));
}

// Sensor k's calibration at the reference temperature from its calibrations at each set's; false (and
// `out` left as it was) when a set did not determine the sensor's gains and offsets.
bool combine_sensor(const std::vector<Calibration>& cals, std::size_t k, double t_ref, double lsb_per_ut,
                    SensorCalibration& out) {
  const std::size_t nj = cals.size();
  std::vector<double> dt(nj);
  for (std::size_t j = 0; j < nj; ++j) dt[j] = cals[j].temperature_c - t_ref;
  for (std::size_t j = 0; j < nj; ++j) {
    const SensorCalibration& s = cals[j].sensors[k];
    if (!s.sigma_gain.allFinite() || !s.sigma_offset_ut.allFinite() || !(s.sigma_gain.minCoeff() > 0.0) ||
        !(s.sigma_offset_ut.minCoeff() > 0.0))
      return false;
  }
  std::vector<double> y(nj), sg(nj);
  for (Eigen::Index i = 0; i < 3; ++i) {
    for (std::size_t j = 0; j < nj; ++j) {
      y[j] = cals[j].sensors[k].gain(i);
      sg[j] = cals[j].sensors[k].sigma_gain(i);
    }
    const LineFit g = fit_line(dt, y, sg);
    out.gain(i) = g.at_ref;
    out.sigma_gain(i) = g.sigma_at_ref;
    out.gain_drift_per_c(i) = g.slope / g.at_ref;
    out.sigma_gain_drift_per_c(i) = g.sigma_slope / g.at_ref;
    for (std::size_t j = 0; j < nj; ++j) {
      y[j] = cals[j].sensors[k].offset_ut(i);
      sg[j] = cals[j].sensors[k].sigma_offset_ut(i);
    }
    const LineFit o = fit_line(dt, y, sg);
    out.offset_ut(i) = o.at_ref;
    out.sigma_offset_ut(i) = o.sigma_at_ref;
    out.offset_drift_ut_per_c(i) = o.slope;
    out.sigma_offset_drift_ut_per_c(i) = o.sigma_slope;
  }
  // T at the reference: each set's T_j D(dt_j) (T_j = T_ref D(dt_j)^-1 scales T_ref's columns), averaged;
  // the rotation and the non-orthogonality: weighted means.
  Eigen::Matrix3d t = Eigen::Matrix3d::Zero(), rsum = Eigen::Matrix3d::Zero();
  Eigen::Vector3d non_w = Eigen::Vector3d::Zero(), non_sum = Eigen::Vector3d::Zero();
  Eigen::Vector3d rot_w = Eigen::Vector3d::Zero();
  for (std::size_t j = 0; j < nj; ++j) {
    const SensorCalibration& s = cals[j].sensors[k];
    const Eigen::Vector3d d = Eigen::Vector3d::Ones() + out.gain_drift_per_c * dt[j];
    t += s.T * d.asDiagonal() / static_cast<double>(nj);
    const Eigen::Vector3d w = s.sigma_non_orthogonality_deg.cwiseAbs2().cwiseInverse();
    non_w += w;
    non_sum += w.cwiseProduct(s.non_orthogonality_deg);
    const double wr = s.sigma_rotation_deg.allFinite() && s.sigma_rotation_deg.maxCoeff() > 0.0
                          ? 1.0 / s.sigma_rotation_deg.squaredNorm()
                          : 1.0;
    rsum += wr * s.R;
    if (s.sigma_rotation_deg.allFinite() && s.sigma_rotation_deg.maxCoeff() > 0.0)
      rot_w += s.sigma_rotation_deg.cwiseAbs2().cwiseInverse();
  }
  out.T = t;
  out.R = k == 0 ? Eigen::Matrix3d::Identity() : project_rotation(rsum);
  out.euler_deg = euler_zyx_deg(out.R);
  const Eigen::Matrix3d inv = (t * 1e6).inverse();  // counts per uT
  const Eigen::Matrix3d dirs = inv.rowwise().normalized();
  out.non_orthogonality_deg =
      Eigen::Vector3d(std::asin(dirs(1, 0)), std::asin(dirs(2, 0)), std::asin(dirs(2, 1))) * kRadToDeg;
  out.sigma_non_orthogonality_deg = non_w.cwiseInverse().cwiseSqrt();
  for (Eigen::Index i = 0; i < 3; ++i) out.gain(i) = inv.row(i).norm() / lsb_per_ut;
  out.offset = (t * 1e6).inverse() * out.offset_ut;  // counts: T O = the offset field at the reference
  out.sigma_rotation_deg = k == 0 ? Eigen::Vector3d::Zero() : Eigen::Vector3d(rot_w.cwiseInverse().cwiseSqrt());
  return true;
}

}  // namespace

Calibration calibrate_over_temperature(std::span<const CalibrationSet> sets, const CalibrationOptions& options) {
  check_sets(sets);
  // One B0 for every set (the same place, the same field): given, else set 0's arbitrary scale, so the
  // gains' drift is not absorbed into a B0 of each set's own.
  CalibrationOptions o = options;
  std::vector<Calibration> cals;
  for (std::size_t j = 0; j < sets.size(); ++j) {
    try {
      cals.push_back(calibrate(sets[j], o));
    } catch (const Error& e) {
      throw Error(fmt::format("calibration set {} ({:.1f} C): {}", j, sets[j].temperature_c, e.what()));
    }
    if (j == 0 && std::isnan(o.field_magnitude_ut)) o.field_magnitude_ut = cals[0].field_magnitude_ut;
  }
  double t_ref = 0.0, lo = INFINITY, hi = -INFINITY;
  std::size_t readings = 0;
  for (const auto& s : sets) {
    t_ref += s.temperature_c / static_cast<double>(sets.size());
    lo = std::min(lo, s.temperature_c);
    hi = std::max(hi, s.temperature_c);
    readings += s.readings();
  }
  // The base: the set nearest the reference temperature (its quality figures stand for the sensor's).
  std::size_t base = 0;
  for (std::size_t j = 1; j < sets.size(); ++j)
    if (std::abs(sets[j].temperature_c - t_ref) < std::abs(sets[base].temperature_c - t_ref)) base = j;
  Calibration cal = cals[base];
  cal.field_magnitude_given = cals[0].field_magnitude_given;
  cal.temperature_c = t_ref;
  cal.temperature_min_c = lo;
  cal.temperature_max_c = hi;
  cal.temperature_compensated = true;
  cal.readings = readings;
  cal.reasons.clear();
  cal.guidance.clear();
  for (std::size_t k = 0; k < cal.size(); ++k) {
    SensorCalibration& s = cal.sensors[k];
    s.reasons.clear();
    s.samples = 0;
    s.saturated = 0;
    for (std::size_t j = 0; j < cals.size(); ++j) {
      const SensorCalibration& sj = cals[j].sensors[k];
      s.samples += sj.samples;
      s.saturated += sj.saturated;
      for (const auto& r : sj.reasons) s.reasons.push_back(fmt::format("at {:.1f} C: {}", sets[j].temperature_c, r));
    }
    if (!combine_sensor(cals, k, t_ref, cal.lsb_per_ut, s))
      s.reasons.emplace_back("its drift cannot be measured: a set did not determine its gains and offsets");
    s.accepted = s.reasons.empty();
  }
  for (std::size_t j = 0; j < cals.size(); ++j) {
    for (const auto& r : cals[j].reasons) cal.reasons.push_back(fmt::format("set {} ({:.1f} C): {}", j, sets[j].temperature_c, r));
    for (const auto& g : cals[j].guidance) cal.guidance.push_back(fmt::format("set {} ({:.1f} C): {}", j, sets[j].temperature_c, g));
  }
  for (std::size_t k = 0; k < cal.size(); ++k)
    if (!cal.sensors[k].accepted && cal.sensors[k].reasons.size() == 1 &&
        cal.sensors[k].reasons[0].starts_with("its drift cannot be measured"))
      cal.reasons.push_back(fmt::format("sensor {}: {}", k, cal.sensors[k].reasons[0]));
  if (!cal.sensors[0].accepted && cal.reasons.empty())
    cal.reasons.emplace_back("sensor 0 (the reference every rotation refers to) is rejected");
  cal.accepted = cal.reasons.empty();
  if (!cal.accepted && !cal.sensors[0].accepted)
    for (auto& s : cal.sensors) s.accepted = false;
  cal.summary = describe_calibration(cal);
  return cal;
}

}  // namespace magtrack
