// Sensor-array calibration (calibration.hpp, docs/calibration.md): input checks, the closed-form starts
// (algebraic ellipsoid fit, Kabsch/Wahba), quality figures, consistency (Eq. 4) and apply(). The Ceres
// refinements live in calibration_solve.cpp.
#include "magtrack/calibration.hpp"

#include <fmt/format.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdlib>
#include <numbers>

#include "calibration_precision.hpp"
#include "calibration_solve.hpp"
#include "magtrack/error.hpp"
#include "magtrack/version.hpp"

namespace magtrack {

namespace {

using calibration_detail::RefineResult;
using calibration_detail::Matrix9d;

constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr double kSaturationFraction = 0.98;  // |count| >= this * full scale: saturated
constexpr std::size_t kMinFitReadings = 10;   // 9 parameters per ellipsoid, plus one

bool count_saturated(int c, double limit) {
  return c <= -8192 || c >= 8191 || std::abs(static_cast<double>(c)) >= limit;
}

struct EllipsoidStart {
  bool ok = false;
  std::string why;
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();  // counts
  Eigen::Matrix3d unit_t = Eigen::Matrix3d::Identity();  // lower-triangular, maps the ellipsoid to the unit sphere
};

// Lower-triangular T with T^T T = M (M symmetric positive definite), positive diagonal.
bool lower_factor(const Eigen::Matrix3d& m, Eigen::Matrix3d& t) {
  Eigen::Matrix3d p = Eigen::Matrix3d::Zero();
  p(0, 2) = p(1, 1) = p(2, 0) = 1.0;
  const Eigen::LLT<Eigen::Matrix3d> llt(p * m * p);
  if (llt.info() != Eigen::Success) return false;
  const Eigen::Matrix3d l = llt.matrixL();
  t = p * l.transpose() * p;
  return true;
}

// Algebraic fit of x^T A x + 2 g^T x + c = 0 (10 coefficients, unit norm) to centred, scaled readings.
EllipsoidStart algebraic_ellipsoid(const Eigen::Matrix3Xd& v) {
  EllipsoidStart out;
  const Eigen::Vector3d mean = v.rowwise().mean();
  const double scale = std::sqrt((v.colwise() - mean).squaredNorm() / static_cast<double>(v.cols()));
  if (!(scale > 0.5)) {  // less than half a count of spread
    out.why = "all its readings are (nearly) identical: the sensor does not respond, or the array was not turned";
    return out;
  }
  Eigen::Matrix<double, 10, 10> s = Eigen::Matrix<double, 10, 10>::Zero();
  for (Eigen::Index n = 0; n < v.cols(); ++n) {
    const Eigen::Vector3d x = (v.col(n) - mean) / scale;
    Eigen::Matrix<double, 10, 1> d;
    d << x(0) * x(0), x(1) * x(1), x(2) * x(2), 2 * x(0) * x(1), 2 * x(0) * x(2), 2 * x(1) * x(2), 2 * x(0),
        2 * x(1), 2 * x(2), 1.0;
    s.selfadjointView<Eigen::Lower>().rankUpdate(d);
  }
  s = s.selfadjointView<Eigen::Lower>();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 10, 10>> es(s);
  if (es.info() != Eigen::Success) {
    out.why = "the ellipsoid fit failed numerically";
    return out;
  }
  // A second (near-)zero eigenvalue: the readings lie on a family of quadrics (a plane or a curve).
  if (es.eigenvalues()(1) < 1e-9 * es.eigenvalues()(9)) {
    out.why = "its readings do not determine an ellipsoid (they lie on a plane or a curve: stuck axis, or too "
              "little rotation)";
    return out;
  }
  const Eigen::Matrix<double, 10, 1> p = es.eigenvectors().col(0);
  Eigen::Matrix3d a;
  a << p(0), p(3), p(4), p(3), p(1), p(5), p(4), p(5), p(2);
  const Eigen::Vector3d g(p(6), p(7), p(8));
  const Eigen::FullPivLU<Eigen::Matrix3d> lu(a);
  if (!lu.isInvertible()) {
    out.why = "its readings fit a degenerate quadric, not an ellipsoid (stuck axis or too little rotation)";
    return out;
  }
  const Eigen::Vector3d centre = -lu.solve(g);
  const double k = centre.dot(a * centre) - p(9);
  const Eigen::Matrix3d m = a / k;
  Eigen::Matrix3d t;
  if (!std::isfinite(k) || k == 0.0 || !lower_factor(m, t)) {
    out.why = "its readings fit a hyperboloid, not an ellipsoid (stuck axis or too little rotation)";
    return out;
  }
  out.offset = mean + scale * centre;
  out.unit_t = t / scale;
  out.ok = true;
  return out;
}

// Equal-area cells: `bands` bands of equal height in z times 2 `bands` sectors in azimuth.
double sphere_coverage(const Eigen::Matrix3Xd& b, int bands) {
  const auto nb = static_cast<std::size_t>(bands);
  std::vector<std::uint8_t> hit(2 * nb * nb, 0);
  for (Eigen::Index n = 0; n < b.cols(); ++n) {
    const double norm = b.col(n).norm();
    if (!(norm > 0.0)) continue;
    const Eigen::Vector3d u = b.col(n) / norm;
    const double fz = (u(2) + 1.0) * 0.5 * static_cast<double>(bands);
    const double fp = (std::atan2(u(1), u(0)) + std::numbers::pi) / (2 * std::numbers::pi) * 2.0 * static_cast<double>(bands);
    const auto iz = std::min(nb - 1, static_cast<std::size_t>(std::max(0.0, fz)));
    const auto ip = std::min(2 * nb - 1, static_cast<std::size_t>(std::max(0.0, fp)));
    hit[iz * 2 * nb + ip] = 1;
  }
  std::size_t visited = 0;
  for (const auto h : hit) visited += h;
  return static_cast<double>(visited) / static_cast<double>(hit.size());
}

// Condition number of the column-scaled Jacobian of r = B0 - |T (V - O)| in (O, lower T).
double fit_condition(const Eigen::Matrix3Xd& v, const Eigen::Vector3d& o, const Eigen::Matrix3d& t) {
  Eigen::Matrix<double, 9, 9> jtj = Eigen::Matrix<double, 9, 9>::Zero();
  for (Eigen::Index n = 0; n < v.cols(); ++n) {
    const Eigen::Vector3d d = v.col(n) - o;
    const Eigen::Vector3d b = t * d;
    const double nb = b.norm();
    if (!(nb > 0.0)) continue;
    jtj.selfadjointView<Eigen::Lower>().rankUpdate(calibration_detail::ellipsoid_jacobian_row(d, b, nb, t));
  }
  jtj = jtj.selfadjointView<Eigen::Lower>();
  const Eigen::Matrix<double, 9, 1> dg = jtj.diagonal();
  for (int i = 0; i < 9; ++i) {
    if (!(dg(i) > 0.0)) return std::numeric_limits<double>::infinity();
  }
  const Eigen::Matrix<double, 9, 1> s = dg.cwiseSqrt().cwiseInverse();
  const Eigen::Matrix<double, 9, 9> scaled = s.asDiagonal() * jtj * s.asDiagonal();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 9, 9>> es(scaled, Eigen::EigenvaluesOnly);
  const double lo = es.eigenvalues()(0), hi = es.eigenvalues()(8);
  if (!(lo > 0.0)) return std::numeric_limits<double>::infinity();
  return std::sqrt(hi / lo);
}

Eigen::Matrix3d kabsch(const Eigen::Matrix3d& h) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Vector3d d(1.0, 1.0, (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0);
  return svd.matrixU() * d.asDiagonal() * svd.matrixV().transpose();
}

Eigen::Vector3d euler_zyx_deg(const Eigen::Matrix3d& r) {
  const double theta = std::asin(std::clamp(-r(2, 0), -1.0, 1.0));
  const double phi = std::atan2(r(2, 1), r(2, 2));
  const double psi = std::atan2(r(1, 0), r(0, 0));
  return Eigen::Vector3d(phi, theta, psi) * kRadToDeg;
}

double median_of(std::array<double, 64>& buf, std::size_t n) {
  const auto mid = static_cast<std::ptrdiff_t>(n / 2);
  std::nth_element(buf.begin(), buf.begin() + mid, buf.begin() + static_cast<std::ptrdiff_t>(n));
  const double hi = buf[n / 2];
  if (n % 2 == 1) return hi;
  const double lo = *std::max_element(buf.begin(), buf.begin() + mid);
  return 0.5 * (lo + hi);
}

// Eq. 4 over per-sensor fields (3 x N each, uT, common frame), valid flags (N x K), usable sensors.
void consistency_core(const std::vector<Eigen::Matrix3Xd>& fields, const std::vector<std::uint8_t>& valid,
                      std::size_t readings, const CalibrationOptions& options, ConsistencyReport& rep) {
  const std::size_t k_count = fields.size();
  rep.e.assign(k_count, 0.0);
  rep.rms_ut.assign(k_count, 0.0);
  rep.alert.assign(k_count, 0);
  std::vector<std::size_t> used(k_count, 0);
  std::array<double, 64> buf{};
  rep.readings = 0;
  for (std::size_t n = 0; n < readings; ++n) {
    std::size_t nv = 0;
    for (std::size_t k = 0; k < k_count && k < 64; ++k) nv += valid[n * k_count + k];
    if (nv < 3) continue;
    ++rep.readings;
    Eigen::Vector3d med;
    for (Eigen::Index i = 0; i < 3; ++i) {
      std::size_t m = 0;
      for (std::size_t k = 0; k < k_count && k < 64; ++k)
        if (valid[n * k_count + k]) buf[m++] = fields[k](i, static_cast<Eigen::Index>(n));
      med(i) = median_of(buf, m);
    }
    for (std::size_t k = 0; k < k_count; ++k) {
      if (!valid[n * k_count + k]) continue;
      rep.e[k] += (fields[k].col(static_cast<Eigen::Index>(n)) - med).squaredNorm();
      ++used[k];
    }
  }
  std::vector<double> finite;
  for (std::size_t k = 0; k < k_count; ++k) {
    if (used[k] < 2) {
      rep.e[k] = rep.rms_ut[k] = std::numeric_limits<double>::quiet_NaN();
      continue;
    }
    rep.e[k] /= static_cast<double>(used[k] - 1);  // uT^2
    rep.rms_ut[k] = std::sqrt(rep.e[k]);
    rep.e[k] *= 1e-12;                             // T^2
    finite.push_back(rep.rms_ut[k]);
  }
  double med_rms = 0.0;
  if (!finite.empty()) {
    std::sort(finite.begin(), finite.end());
    const std::size_t h = finite.size() / 2;
    med_rms = finite.size() % 2 ? finite[h] : 0.5 * (finite[h - 1] + finite[h]);
  }
  rep.threshold_ut = std::max(options.consistency_alert_ut, options.consistency_alert_factor * med_rms);
  rep.message.clear();
  for (std::size_t k = 0; k < k_count; ++k) {
    if (std::isfinite(rep.rms_ut[k]) && rep.rms_ut[k] > rep.threshold_ut) {
      rep.alert[k] = 1;
      rep.message += fmt::format(
          "sensor {} is inconsistent with the others ({:.2f} uT rms from the median against a threshold of {:.2f} "
          "uT): it has drifted or moved; recalibrate or exclude it\n",
          k, rep.rms_ut[k], rep.threshold_ut);
    }
  }
  if (rep.message.empty()) rep.message = fmt::format("all sensors consistent (threshold {:.2f} uT)", rep.threshold_ut);
}

}  // namespace

// ---------------------------------------------------------------------------------------------------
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

bool ConsistencyReport::any_alert() const {
  return std::any_of(alert.begin(), alert.end(), [](std::uint8_t a) { return a != 0; });
}

// ---------------------------------------------------------------------------------------------------
namespace {

// B = F R T (V / (1 + g dt) - O) - F R d dt of one sensor at dt degC from the reference (dt = 0: Eq. 2/3).
Eigen::Vector3d calibrated_field(const Calibration& cal, const SensorCalibration& s, const Eigen::Vector3d& v, double dt) {
  if (dt == 0.0) return cal.reference_orientation * (s.R * (s.T * (v - s.offset)));
  const Eigen::Vector3d scaled = v.cwiseQuotient((Eigen::Vector3d::Ones() + s.gain_drift_per_c * dt));
  return cal.reference_orientation * (s.R * (s.T * (scaled - s.offset) - s.offset_drift_ut_per_c * (dt * 1e-6)));
}

// The calibration's sensor for a slot: the first k with ids[k] == slot (k == slot without ids), or
// k_count when none is.
std::size_t sensor_index(const std::vector<int>& ids, std::size_t k_count, std::size_t slot) noexcept {
  if (ids.empty()) return slot < k_count ? slot : k_count;
  for (std::size_t i = 0; i < k_count; ++i)
    if (static_cast<std::size_t>(ids[i]) == slot) return i;
  return k_count;
}

double drift_interval(const Calibration& cal, double temperature_c) {
  if (!cal.temperature_compensated || !std::isfinite(temperature_c) || !std::isfinite(cal.temperature_c)) return 0.0;
  return temperature_c - cal.temperature_c;
}

}  // namespace

void Calibration::apply(std::span<const std::int16_t> counts, FieldFrame& out,
                        std::span<const std::uint8_t> saturation) const {
  apply(counts, out, saturation, std::numeric_limits<double>::quiet_NaN());
}

void Calibration::apply(std::span<const std::int16_t> counts, FieldFrame& out, std::span<const std::uint8_t> saturation,
                        double board_temperature_c) const {
  const std::size_t k_count = sensors.size();
  if (out.size() != k_count) out.resize(k_count);
  const double limit = kSaturationFraction * full_scale_ut * lsb_per_ut;
  const double dt = drift_interval(*this, board_temperature_c);
  for (std::size_t k = 0; k < k_count; ++k) {
    const auto col = static_cast<Eigen::Index>(k);
    if (3 * k + 2 >= counts.size()) {
      out.valid[k] = 0;
      out.field.col(col).setZero();
      continue;
    }
    const SensorCalibration& s = sensors[k];
    const Eigen::Vector3d v(counts[3 * k], counts[3 * k + 1], counts[3 * k + 2]);
    out.field.col(col) = calibrated_field(*this, s, v, dt);
    bool ok = s.accepted;
    for (std::size_t i = 0; i < 3; ++i) ok = ok && !count_saturated(counts[3 * k + i], limit);
    if (!saturation.empty() && (k >= saturation.size() || saturation[k] != 0)) ok = false;
    out.valid[k] = ok ? 1 : 0;
  }
}

void Calibration::apply(const RawFrame& frame, FieldFrame& out) const noexcept {
  apply(frame, out, std::numeric_limits<double>::quiet_NaN());
}

void Calibration::apply(const RawFrame& frame, FieldFrame& out, double board_temperature_c) const noexcept {
  const std::size_t k_count = sensors.size();
  if (out.size() != k_count) out.resize(k_count);
  const double limit = kSaturationFraction * full_scale_ut * lsb_per_ut;
  const double dt = drift_interval(*this, board_temperature_c);
  for (std::size_t k = 0; k < k_count; ++k) out.valid[k] = 0;
  out.field.setZero();
  out.sequence = frame.sequence;
  SensorMap remaining = frame.sensor_map;  // column c is the map's c-th set bit (sensor_slot, one bit a step)
  for (std::size_t c = 0; c < frame.num_sensors && c < RawFrame::kMaxSensors; ++c) {
    std::size_t slot = RawFrame::kMaxSensors;
    if (remaining != 0) {
      slot = static_cast<std::size_t>(std::countr_zero(remaining));
      remaining &= remaining - 1;
    }
    const std::size_t k = sensor_index(ids, k_count, slot);
    if (k == k_count) continue;
    const SensorCalibration& s = sensors[k];
    const Eigen::Vector3d v(frame.count(c, 0), frame.count(c, 1), frame.count(c, 2));
    out.field.col(static_cast<Eigen::Index>(k)) = calibrated_field(*this, s, v, dt);
    bool ok = s.accepted;
    for (std::size_t i = 0; i < 3; ++i) ok = ok && !count_saturated(frame.count(c, i), limit);
    out.valid[k] = ok ? 1 : 0;
  }
}

// ---------------------------------------------------------------------------------------------------
namespace {

std::string temperature_words(const Calibration& cal) {
  if (!std::isfinite(cal.temperature_c)) return "temperature unknown";
  if (cal.temperature_compensated)
    return fmt::format("temperature-compensated over {:.1f} to {:.1f} C (reference {:.1f} C)", cal.temperature_min_c,
                       cal.temperature_max_c, cal.temperature_c);
  return fmt::format("taken at {:.1f} C", cal.temperature_c);
}

// The standard errors of every sensor's parameters, and the drift coefficients when measured.
std::string precision_table(const Calibration& cal) {
  std::string out = "precision (1 sigma):\n k  offset nT (x y z)     gain % (x y z)           nonorth deg (a b c)    "
                    "rotation deg (x y z)\n";
  for (std::size_t k = 0; k < cal.size(); ++k) {
    const SensorCalibration& s = cal.sensors[k];
    out += fmt::format("{:2d} {:5.1f} {:5.1f} {:5.1f}   {:6.4f} {:6.4f} {:6.4f}   {:6.4f} {:6.4f} {:6.4f}   "
                       "{:6.4f} {:6.4f} {:6.4f}\n",
                       k, 1e3 * s.sigma_offset_ut(0), 1e3 * s.sigma_offset_ut(1), 1e3 * s.sigma_offset_ut(2),
                       100 * s.sigma_gain(0), 100 * s.sigma_gain(1), 100 * s.sigma_gain(2), s.sigma_non_orthogonality_deg(0),
                       s.sigma_non_orthogonality_deg(1), s.sigma_non_orthogonality_deg(2), s.sigma_rotation_deg(0),
                       s.sigma_rotation_deg(1), s.sigma_rotation_deg(2));
  }
  if (!cal.temperature_compensated) return out;
  out += "temperature drift (+- 1 sigma):\n k  offset nT/C (x y z)                      gain %/C (x y z)\n";
  for (std::size_t k = 0; k < cal.size(); ++k) {
    const SensorCalibration& s = cal.sensors[k];
    std::string line = fmt::format("{:2d}", k);
    for (Eigen::Index i = 0; i < 3; ++i)
      line += fmt::format(" {:6.1f}+-{:<4.1f}", 1e3 * s.offset_drift_ut_per_c(i), 1e3 * s.sigma_offset_drift_ut_per_c(i));
    line += "  ";
    for (Eigen::Index i = 0; i < 3; ++i)
      line += fmt::format(" {:7.4f}+-{:<6.4f}", 100 * s.gain_drift_per_c(i), 100 * s.sigma_gain_drift_per_c(i));
    out += line + "\n";
  }
  return out;
}

}  // namespace

std::string describe_calibration(const Calibration& cal) {
  const std::size_t kk = cal.size();
  std::string out = fmt::format("{} readings, {} sensors, {} parameters; B0 = {:.3f} uT ({}); {}\n", cal.readings, kk,
                                cal.num_parameters(), cal.field_magnitude_ut,
                                cal.field_magnitude_given ? "given" : "arbitrary: the mean field at nominal sensitivity",
                                temperature_words(cal));
  out += " k  offset uT (x y z)         gain (x y z)          nonorth deg        euler deg (phi theta psi)  "
         "res uT  align uT  cover  cond    rms(E) uT  verdict\n";
  for (std::size_t k = 0; k < kk; ++k) {
    const SensorCalibration& s = cal.sensors[k];
    out += fmt::format("{:2d} {:7.3f} {:7.3f} {:7.3f}  {:6.4f} {:6.4f} {:6.4f}  {:6.3f} {:6.3f} {:6.3f}  "
                       "{:7.3f} {:7.3f} {:7.3f}  {:6.3f}  {:7.3f}  {:5.2f}  {:6.2f}  {:8.3f}  {}\n",
                       k, s.offset_ut(0), s.offset_ut(1), s.offset_ut(2), s.gain(0), s.gain(1), s.gain(2),
                       s.non_orthogonality_deg(0), s.non_orthogonality_deg(1), s.non_orthogonality_deg(2),
                       s.euler_deg(0), s.euler_deg(1), s.euler_deg(2), s.residual_rms_ut, s.alignment_rms_ut,
                       s.coverage, s.condition, std::sqrt(s.consistency) * 1e6, s.accepted ? "accepted" : "REJECTED");
  }
  out += precision_table(cal);
  out += cal.accepted ? "verdict: accepted\n" : "verdict: rejected\n";
  for (const auto& r : cal.reasons) out += "  " + r + "\n";
  if (!cal.guidance.empty()) out += "what to do:\n";
  for (const auto& g : cal.guidance) out += "  " + g + "\n";
  return out;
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

// ---------------------------------------------------------------------------------------------------
const char* to_string(TemperatureCheck::Verdict v) {
  switch (v) {
    case TemperatureCheck::Verdict::kOk: return "ok";
    case TemperatureCheck::Verdict::kRecalibrate: return "recalibrate";
    case TemperatureCheck::Verdict::kUnknown: return "unknown";
  }
  return "unknown";
}

TemperatureCheck check_temperature(const Calibration& calibration, double temperature_c, double threshold_c) noexcept {
  TemperatureCheck c;
  c.calibration_c = calibration.temperature_c;
  // A file without a range (or a hand-made calibration): the one temperature.
  c.calibration_min_c = std::isfinite(calibration.temperature_min_c) ? calibration.temperature_min_c : calibration.temperature_c;
  c.calibration_max_c = std::isfinite(calibration.temperature_max_c) ? calibration.temperature_max_c : calibration.temperature_c;
  c.reading_c = temperature_c;
  c.threshold_c = threshold_c;
  if (!std::isfinite(c.calibration_min_c) || !std::isfinite(c.calibration_max_c) || !std::isfinite(temperature_c) ||
      !(std::isfinite(threshold_c) && threshold_c > 0.0))
    return c;  // kUnknown
  c.difference_c = temperature_c > c.calibration_max_c   ? temperature_c - c.calibration_max_c
                   : temperature_c < c.calibration_min_c ? temperature_c - c.calibration_min_c
                                                         : 0.0;
  c.verdict = std::abs(c.difference_c) > threshold_c ? TemperatureCheck::Verdict::kRecalibrate
                                                     : TemperatureCheck::Verdict::kOk;
  return c;
}

std::string TemperatureCheck::message() const {
  if (!(std::isfinite(threshold_c) && threshold_c > 0.0))
    return fmt::format("temperature check: the threshold {} C is no positive number", threshold_c);
  const bool known = std::isfinite(calibration_min_c) && std::isfinite(calibration_max_c);
  if (!known && !std::isfinite(reading_c))
    return "temperature unknown, and the calibration's too: cannot tell whether to recalibrate";
  if (!known)
    return fmt::format("temperature {:.1f} C, but the calibration's temperature is unknown: cannot tell whether "
                       "to recalibrate",
                       reading_c);
  const bool range = calibration_max_c > calibration_min_c;
  const std::string what = range ? fmt::format("the calibrated range {:.1f} to {:.1f} C", calibration_min_c, calibration_max_c)
                                 : fmt::format("the calibration's {:.1f} C", calibration_min_c);
  if (!std::isfinite(reading_c))
    return fmt::format("temperature unknown (the calibration was taken at {}): cannot tell whether to recalibrate",
                       range ? fmt::format("{:.1f} to {:.1f} C", calibration_min_c, calibration_max_c)
                             : fmt::format("{:.1f} C", calibration_min_c));
  if (range && difference_c == 0.0)
    return fmt::format("temperature {:.1f} C is within {}", reading_c, what);
  const char* side = difference_c >= 0.0 ? "above" : "below";
  if (verdict == Verdict::kRecalibrate)
    return fmt::format("temperature {:.1f} C is {:.1f} C {} {} (more than {:.1f} C): recalibrate", reading_c,
                       std::abs(difference_c), side, what, threshold_c);
  return fmt::format("temperature {:.1f} C is {:.1f} C {} {} (within {:.1f} C)", reading_c, std::abs(difference_c), side,
                     what, threshold_c);
}

CoverageMap coverage_map(const Calibration& calibration, const CalibrationSet& set, std::size_t sensor, int bands) {
  if (sensor >= calibration.size() || set.num_sensors != calibration.size())
    throw Error(fmt::format("coverage_map: sensor {} of a calibration of {} sensors and a set of {}", sensor,
                            calibration.size(), set.num_sensors));
  if (bands < 1 || bands > 100) throw Error("coverage_map: bands must be in 1..100");
  CoverageMap map;
  map.bands = bands;
  const auto nb = static_cast<std::size_t>(bands);
  map.counts.assign(2 * nb * nb, 0);
  const SensorCalibration& s = calibration.sensors[sensor];
  const Eigen::Matrix3d m = calibration.reference_orientation * s.R * s.T;
  for (std::size_t n = 0; n < set.readings(); ++n) {
    if (set.is_saturated(n, sensor)) continue;
    const Eigen::Vector3d v(set.count(n, sensor, 0), set.count(n, sensor, 1), set.count(n, sensor, 2));
    const Eigen::Vector3d b = m * (v - s.offset);
    const double norm = b.norm();
    if (!(norm > 0.0)) continue;
    const Eigen::Vector3d u = b / norm;
    const double fz = (u(2) + 1.0) * 0.5 * static_cast<double>(bands);
    const double fp = (std::atan2(u(1), u(0)) + std::numbers::pi) / (2 * std::numbers::pi) * 2.0 * static_cast<double>(bands);
    const auto iz = std::min(nb - 1, static_cast<std::size_t>(std::max(0.0, fz)));
    const auto ip = std::min(2 * nb - 1, static_cast<std::size_t>(std::max(0.0, fp)));
    ++map.counts[iz * 2 * nb + ip];
  }
  return map;
}

// ---------------------------------------------------------------------------------------------------
ConsistencyReport consistency(const Calibration& calibration, const CalibrationSet& recording,
                              const CalibrationOptions& options) {
  std::string error;
  if (!options.IsValid(&error)) throw Error(error);
  const std::size_t kk = calibration.size();
  if (recording.num_sensors != kk)
    throw Error(fmt::format("consistency: the recording has {} sensors, the calibration {}", recording.num_sensors, kk));
  if (kk == 0 || recording.counts.size() % (3 * kk) != 0)
    throw Error("consistency: the recording's counts are not a whole number of readings");
  const std::size_t nn = recording.readings();
  std::vector<Eigen::Matrix3Xd> fields(kk, Eigen::Matrix3Xd::Zero(3, static_cast<Eigen::Index>(nn)));
  std::vector<std::uint8_t> valid(nn * kk, 0);
  FieldFrame frame(kk);
  for (std::size_t n = 0; n < nn; ++n) {
    const std::span<const std::int16_t> row(recording.counts.data() + 3 * kk * n, 3 * kk);
    std::span<const std::uint8_t> sat;
    if (!recording.saturated.empty()) sat = std::span<const std::uint8_t>(recording.saturated.data() + kk * n, kk);
    calibration.apply(row, frame, sat);
    for (std::size_t k = 0; k < kk; ++k) {
      fields[k].col(static_cast<Eigen::Index>(n)) = frame.field.col(static_cast<Eigen::Index>(k)) * 1e6;
      valid[n * kk + k] = frame.valid[k];
    }
  }
  ConsistencyReport rep;
  consistency_core(fields, valid, nn, options, rep);
  return rep;
}

Calibration nominal_calibration(const SensorArray& array, double lsb_per_ut, double full_scale_ut) {
  Calibration c;
  c.lsb_per_ut = lsb_per_ut;
  c.full_scale_ut = full_scale_ut;
  c.accepted = true;
  c.sensors.resize(array.size());
  for (std::size_t k = 0; k < array.size(); ++k) {
    SensorCalibration& s = c.sensors[k];
    s.T = Eigen::Matrix3d::Identity() * (1e-6 / lsb_per_ut);
    s.R = array.sensors[k].orientation;
    s.accepted = true;
    c.ids.push_back(array.sensors[k].id);
  }
  c.summary = "nominal calibration (datasheet sensitivity, no offsets, nominal orientations)";
  return c;
}

}  // namespace magtrack
