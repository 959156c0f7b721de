// Synthetic sensor model: random numbers, per-sensor error model, the simulated array and stream.
#include "magtrack/sim.hpp"

#include <Eigen/Geometry>
#include <Eigen/LU>

#include <algorithm>
#include <cmath>
#include <utility>

#include "magtrack/error.hpp"

namespace magtrack::sim {

// --- Rng ---------------------------------------------------------------------------------------------
double Rng::uniform() {
  return static_cast<double>(engine_() >> 11) * 0x1.0p-53;
}

double Rng::normal() {
  if (has_spare_) {
    has_spare_ = false;
    return spare_;
  }
  double u = 0.0, v = 0.0, s = 0.0;
  do {
    u = 2.0 * uniform() - 1.0;
    v = 2.0 * uniform() - 1.0;
    s = u * u + v * v;
  } while (s >= 1.0 || s == 0.0);
  const double f = std::sqrt(-2.0 * std::log(s) / s);
  spare_ = v * f;
  has_spare_ = true;
  return u * f;
}

Eigen::Vector3d Rng::unit_vector() {
  for (;;) {
    const Eigen::Vector3d v = normal3();
    const double n = v.norm();
    if (n > 1e-6) return v / n;
  }
}

// --- Range -------------------------------------------------------------------------------------------
double full_scale(Range r) { return r == Range::k200uT ? 200e-6 : 500e-6; }
double sensitivity(Range r) { return r == Range::k200uT ? 13.2e6 : 6.6e6; }

// --- SensorErrorModel --------------------------------------------------------------------------------
SensorErrorModel SensorErrorModel::random(Rng& rng, const SensorErrorOptions& o) {
  SensorErrorModel e;
  // Fixed draw order (part of the seed's meaning): offset, gain, non-orthogonality, mounting, position,
  // offset tempco.
  e.offset = o.offset_sigma * rng.normal3();
  e.gain = Eigen::Vector3d::Ones() + o.gain_sigma * rng.normal3();
  for (int i = 0; i < 3; ++i) e.non_orthogonality[i] = rng.uniform(-o.non_orthogonality_max, o.non_orthogonality_max);
  for (int i = 0; i < 3; ++i) e.mounting_rotation[i] = rng.uniform(-o.mounting_max, o.mounting_max);
  e.position_error = o.position_sigma * rng.normal3();
  e.gain_tempco = o.gain_tempco;
  e.offset_tempco = o.offset_tempco_sigma * rng.normal3();
  return e;
}

Eigen::Matrix3d SensorErrorModel::sensing_directions() const {
  const double a = non_orthogonality[0], b = non_orthogonality[1], c = non_orthogonality[2];
  const double sb = std::sin(b), sc = std::sin(c);
  Eigen::Matrix3d s;
  s << 1.0, 0.0, 0.0,                                  //
      std::sin(a), std::cos(a), 0.0,                   //
      sb, sc, std::sqrt(std::max(0.0, 1.0 - sb * sb - sc * sc));
  return s;
}

Eigen::Matrix3d SensorErrorModel::response(double temperature_c) const {
  const double k = 1.0 + gain_tempco * (temperature_c - kReferenceTemperatureC);
  return (k * gain).asDiagonal() * sensing_directions();
}

Eigen::Matrix3d SensorErrorModel::T(double lsb_per_tesla, double temperature_c) const {
  return (lsb_per_tesla * response(temperature_c)).inverse();
}

Eigen::Vector3d SensorErrorModel::O(double lsb_per_tesla, double temperature_c) const {
  return lsb_per_tesla * response(temperature_c) * offset_at(temperature_c);
}

Eigen::Vector3d SensorErrorModel::offset_at(double temperature_c) const {
  return offset + offset_tempco * (temperature_c - kReferenceTemperatureC);
}

Eigen::Matrix3d SensorErrorModel::R(const Eigen::Matrix3d& nominal_orientation) const {
  const double angle = mounting_rotation.norm();
  if (angle == 0.0) return nominal_orientation;
  return nominal_orientation * Eigen::AngleAxisd(angle, mounting_rotation / angle).toRotationMatrix();
}

// --- SyntheticArray ----------------------------------------------------------------------------------
SyntheticArray::SyntheticArray(SensorArray g) : geometry(std::move(g)), errors(geometry.size()) {
  geometry.validate();
}

SyntheticArray SyntheticArray::with_random_errors(SensorArray g, std::uint64_t seed, const SensorErrorOptions& options) {
  SyntheticArray a(std::move(g));
  Rng rng(seed);
  for (SensorErrorModel& e : a.errors) e = SensorErrorModel::random(rng, options);
  if (options.reference_sensor_aligned && !a.errors.empty()) a.errors.front().mounting_rotation.setZero();
  return a;
}

Eigen::Matrix3d SyntheticArray::T(std::size_t k) const { return errors.at(k).T(lsb_per_tesla(), temperature_c); }
Eigen::Vector3d SyntheticArray::O(std::size_t k) const { return errors.at(k).O(lsb_per_tesla(), temperature_c); }
Eigen::Matrix3d SyntheticArray::R(std::size_t k) const { return errors.at(k).R(geometry.sensors.at(k).orientation); }

SensorArray SyntheticArray::true_geometry() const {
  SensorArray a = geometry;
  for (std::size_t k = 0; k < a.size(); ++k) {
    a.sensors[k].position += errors.at(k).position_error;
    a.sensors[k].orientation = R(k);
  }
  return a;
}

Eigen::Matrix3Xd SyntheticArray::true_field(const SceneState& state) const {
  if (errors.size() != geometry.size()) throw Error("SyntheticArray: errors and geometry differ in size");
  Eigen::Matrix3Xd b(3, static_cast<Eigen::Index>(size()));
  for (std::size_t k = 0; k < size(); ++k)
    b.col(static_cast<Eigen::Index>(k)) = state.field_at(geometry.sensors[k].position + errors[k].position_error);
  return b;
}

void SyntheticArray::quantise(const Eigen::Matrix3Xd& sensor_field, std::vector<std::int16_t>& counts,
                              std::vector<std::uint8_t>& saturated) const {
  const std::size_t n = size();
  if (static_cast<std::size_t>(sensor_field.cols()) != n) throw Error("SyntheticArray::quantise: wrong column count");
  counts.assign(3 * n, 0);
  saturated.assign(n, 0);
  const double fs = full_scale(range);
  const double s = lsb_per_tesla();
  for (std::size_t k = 0; k < n; ++k) {
    const SensorErrorModel& e = errors[k];
    const Eigen::Matrix3d dirs = e.sensing_directions();
    const double kt = 1.0 + e.gain_tempco * (temperature_c - kReferenceTemperatureC);
    const Eigen::Vector3d along = dirs * sensor_field.col(static_cast<Eigen::Index>(k));  // T along each axis
    const Eigen::Vector3d off = dirs * e.offset_at(temperature_c);
    std::uint8_t flags = 0;
    for (Eigen::Index i = 0; i < 3; ++i) {
      double f = along[i];
      if (std::abs(f) > fs) {
        f = std::copysign(fs, f);
        flags = static_cast<std::uint8_t>(flags | (1u << i));
      }
      double v = std::nearbyint(s * kt * e.gain[i] * (f + off[i]));
      if (!(v >= kCountMin && v <= kCountMax)) {  // also catches NaN
        v = std::isnan(v) ? 0.0 : std::clamp(v, static_cast<double>(kCountMin), static_cast<double>(kCountMax));
        flags = static_cast<std::uint8_t>(flags | (1u << i));
      }
      counts[3 * k + static_cast<std::size_t>(i)] = static_cast<std::int16_t>(v);
    }
    saturated[k] = flags;
  }
}

SyntheticFrame SyntheticArray::sample(const SceneState& state, Rng& rng, std::uint64_t sequence) const {
  SyntheticFrame f;
  f.sequence = sequence;
  f.time = state.time;
  f.temperature_c = temperature_c;
  f.truth = true_field(state);
  f.state = state;
  const std::size_t n = size();
  f.ideal.resize(n);
  f.ideal.sequence = sequence;
  f.ideal.time = state.time;
  f.ideal.temperature_c = temperature_c;
  Eigen::Matrix3Xd sensor_field(3, static_cast<Eigen::Index>(n));
  for (std::size_t k = 0; k < n; ++k) {
    const auto c = static_cast<Eigen::Index>(k);
    const Eigen::Matrix3d r = R(k);
    const Eigen::Vector3d noise = noise_sigma.cwiseProduct(rng.normal3());
    const Eigen::Vector3d bs = r.transpose() * f.truth.col(c) + noise;
    sensor_field.col(c) = bs;
    f.ideal.field.col(c) = r * bs;
  }
  quantise(sensor_field, f.counts, f.saturated);
  return f;
}

RawFrame to_raw_frame(const SyntheticFrame& frame, const SensorArray& geometry, std::uint64_t receive_time_ns) {
  const std::size_t n = geometry.size();
  if (frame.counts.size() != 3 * n) throw Error("to_raw_frame: frame and geometry differ in sensor count");
  if (n == 0 || n > RawFrame::kMaxSensors) throw Error("to_raw_frame: sensor count out of range");
  RawFrame raw;
  raw.wire_seq = static_cast<std::uint16_t>(frame.sequence % wire::kSeqModulo);
  raw.sequence = frame.sequence;
  raw.num_sensors = static_cast<std::uint16_t>(n);
  raw.receive_time_ns = receive_time_ns;
  std::vector<std::size_t> order(n);
  for (std::size_t k = 0; k < n; ++k) order[k] = k;
  std::sort(order.begin(), order.end(),
            [&](std::size_t a, std::size_t b) { return geometry.sensors[a].id < geometry.sensors[b].id; });
  for (std::size_t c = 0; c < n; ++c) {
    const std::size_t k = order[c];
    const int id = geometry.sensors[k].id;
    if (id < 0 || id >= static_cast<int>(RawFrame::kMaxSensors)) throw Error("to_raw_frame: sensor id out of range");
    raw.sensor_map |= SensorMap{1} << static_cast<unsigned>(id);
    for (std::size_t i = 0; i < 3; ++i) raw.counts[3 * c + i] = frame.counts[3 * k + i];
  }
  return raw;
}

// --- SyntheticStream ---------------------------------------------------------------------------------
SyntheticStream::SyntheticStream(SyntheticArray array, Scene scene, std::uint64_t seed, double rate_hz, double t0)
    : array_(std::move(array)), scene_(std::move(scene)), rng_(seed), rate_hz_(rate_hz), t0_(t0) {
  if (!(rate_hz > 0.0) || !std::isfinite(rate_hz)) throw Error("SyntheticStream: rate_hz must be positive");
}

SyntheticFrame SyntheticStream::next() {
  const double t = t0_ + static_cast<double>(sequence_) / rate_hz_;
  SyntheticFrame f = array_.sample(scene_.at(t), rng_, sequence_);
  ++sequence_;
  return f;
}

}  // namespace magtrack::sim
