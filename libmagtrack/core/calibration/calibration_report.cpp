// What the calibration says about itself and about a recording: its description, the temperature
// check, the coverage map and the consistency test (Eq. 4).
#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include "base/stats.hpp"
#include "calibration/calibration_internal.hpp"
#include "magtrack/calibration.hpp"
#include "magtrack/error.hpp"

namespace magtrack {

namespace calibration_detail {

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
      med(i) = stats::median(std::span<double>(buf.data(), m));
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
  const double med_rms = finite.empty() ? 0.0 : stats::median(finite);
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

}  // namespace calibration_detail

bool ConsistencyReport::any_alert() const {
  return std::any_of(alert.begin(), alert.end(), [](std::uint8_t a) { return a != 0; });
}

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
    ++map.counts[calibration_detail::sphere_cell(b / norm, bands)];
  }
  return map;
}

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
  calibration_detail::consistency_core(fields, valid, nn, options, rep);
  return rep;
}

}  // namespace magtrack
