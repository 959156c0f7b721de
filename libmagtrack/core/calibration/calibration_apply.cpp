// Calibration::apply, the real-time step from raw counts to tesla (Eqs. 2 and 3, with the temperature
// drift), and the nominal calibration that stands in for a measured one.
#include <Eigen/Core>

#include <cmath>
#include <span>
#include <vector>

#include "calibration/calibration_internal.hpp"
#include "magtrack/calibration.hpp"
#include "magtrack/geometry.hpp"

namespace magtrack {

using calibration_detail::count_saturated;
using calibration_detail::kSaturationFraction;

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
