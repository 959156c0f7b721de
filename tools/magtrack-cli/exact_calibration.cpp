#include "exact_calibration.hpp"

#include <cmath>

namespace magtrack::cli {

ExactCalibration::ExactCalibration(const sim::SyntheticArray& array) {
  index_of_slot_.fill(-1);
  const double s = array.lsb_per_tesla();
  const double fs = sim::full_scale(array.range);
  sensors_.resize(array.size());
  for (std::size_t k = 0; k < array.size(); ++k) {
    Sensor& c = sensors_[k];
    c.id = array.geometry.sensors[k].id;
    c.rt = array.R(k) * array.T(k);
    c.offset = array.O(k);
    // Channel i reads s G_i (f_i + (S offset)_i) with f_i clipped at +-FS, and O_i = s G_i (S offset)_i, so a
    // clipped channel has |V_i - O_i| = s G_i FS. G_i is the diagonal of the response G S over S's diagonal.
    const sim::SensorErrorModel& e = array.errors[k];
    const Eigen::Matrix3d response = e.response(array.temperature_c);
    const Eigen::Matrix3d directions = e.sensing_directions();
    for (int i = 0; i < 3; ++i) c.clip(i) = s * fs * response(i, i) / directions(i, i) - 1.0;
    if (c.id >= 0 && c.id < static_cast<int>(RawFrame::kMaxSensors))
      index_of_slot_[static_cast<std::size_t>(c.id)] = static_cast<int>(k);
  }
}

std::size_t ExactCalibration::apply(const RawFrame& raw, FieldFrame* out) const {
  if (out->size() != sensors_.size()) out->resize(sensors_.size());
  out->sequence = raw.sequence;
  out->field.setZero();
  for (auto& v : out->valid) v = 0;
  std::size_t valid = 0;
  for (std::size_t c = 0; c < raw.sensors; ++c) {
    const std::size_t slot = sensor_slot(raw.sensor_map, c);
    if (slot >= RawFrame::kMaxSensors) break;
    const int k = index_of_slot_[slot];
    if (k < 0) continue;  // a slot the array does not describe
    const Sensor& sensor = sensors_[static_cast<std::size_t>(k)];
    Eigen::Vector3d v;
    bool ok = true;
    for (std::size_t i = 0; i < 3; ++i) {
      const int count = raw.count(c, i);
      if (count <= sim::kCountMin || count >= sim::kCountMax) ok = false;
      v(static_cast<Eigen::Index>(i)) = static_cast<double>(count) - sensor.offset(static_cast<Eigen::Index>(i));
      if (std::abs(v(static_cast<Eigen::Index>(i))) >= sensor.clip(static_cast<Eigen::Index>(i))) ok = false;
    }
    out->field.col(k) = sensor.rt * v;
    out->valid[static_cast<std::size_t>(k)] = ok ? 1 : 0;
    if (ok) ++valid;
  }
  return valid;
}

}  // namespace magtrack::cli
