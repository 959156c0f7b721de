#include "magtrack/sim_device.hpp"

#include <fmt/format.h>

#include <Eigen/Geometry>

#include <charconv>
#include <cmath>

#include "magtrack/error.hpp"

namespace magtrack::sim {
namespace {

constexpr std::array<std::string_view, 7> kSceneNames{"circle", "static", "zsweep", "rotating", "fast-circle", "two-magnets", "three-magnets"};

// Independent seeds for the separate random streams of one run (splitmix64 of seed and stream number).
std::uint64_t derive_seed(std::uint64_t seed, std::uint64_t stream) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ull * (stream + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

SyntheticArray make_device(const SensorArray& geometry, std::uint64_t seed, double noise_ut, double temperature_c) {
  // Random non-idealities from the seed; white noise from a derived seed (SyntheticStream).
  SyntheticArray device = SyntheticArray::with_random_errors(geometry, seed);
  device.noise_sigma = Eigen::Vector3d::Constant(noise_ut * 1e-6);
  if (std::isfinite(temperature_c)) device.temperature_c = temperature_c;
  return device;
}

Scene static_scene() {
  // The magnet held still off the axis, tilted, in the default background.
  Dipole d;
  d.position = Eigen::Vector3d(5e-3, -4e-3, 30e-3);
  d.moment = Eigen::Vector3d(1.0, 0.5, 0.8).normalized() * default_magnet_moment();
  Scene s;
  s.magnets.push_back({MagnetTrajectory::fixed(d), MagnetShape::point_dipole()});
  s.background = BackgroundField::constant();
  return s;
}

Scene with_magnet(Scene s, const MagnetShape& magnet) {
  for (Magnet& m : s.magnets) m.shape = magnet;
  return s;
}

}  // namespace

std::span<const std::string_view> scene_names() noexcept { return kSceneNames; }

Scene scene_by_name(std::string_view name) {
  if (name == "circle") return Scene::paper_circle();
  if (name == "rotating") return Scene::paper_rotating();
  if (name == "zsweep") return Scene::paper_z_sweep();
  if (name == "static") return static_scene();
  if (name == "fast-circle") {
    Scene s = Scene::paper_circle();
    s.magnets.front().trajectory = MagnetTrajectory::circle(10e-3, 26e-3, 0.5);
    return s;
  }
  if (name == "two-magnets") return Scene::two_magnets();
  if (name == "three-magnets") return Scene::three_magnets();
  throw Error(fmt::format("scene '{}': unknown; use circle, static, zsweep, rotating, fast-circle, two-magnets or three-magnets", name));
}

SensorArray scene_array(std::string_view name) {
  if (name == "two-magnets" || name == "three-magnets") return SensorArray::grid(4, 4, 15e-3, 0.0, 2);
  return SensorArray::paper_3_plus_5();
}

Calibration exact_calibration(const SyntheticArray& array) {
  Calibration c;
  c.lsb_per_ut = array.lsb_per_tesla() * 1e-6;
  c.full_scale_ut = full_scale(array.range) * 1e6;
  c.temperature_c = array.temperature_c;
  c.field_magnitude_ut = kDefaultEarthField.norm() * 1e6;
  c.accepted = true;
  // The calibration file's convention: R_k maps sensor k onto sensor 0 (R_0 = I), and the reference
  // orientation maps sensor 0 onto the array frame, so F R_k T_k = R(k) T(k).
  const Eigen::Matrix3d r0 = array.R(0);
  c.reference_orientation = r0;
  c.sensors.resize(array.size());
  for (std::size_t k = 0; k < array.size(); ++k) {
    SensorCalibration& s = c.sensors[k];
    s.offset = array.O(k);
    s.T = array.T(k);
    s.R = k == 0 ? Eigen::Matrix3d::Identity() : Eigen::Matrix3d(r0.transpose() * array.R(k));
    s.accepted = true;
    c.ids.push_back(array.geometry.sensors[k].id);
  }
  c.summary = "exact calibration of the simulated array (the simulator's own sensor errors)";
  return c;
}

CalibrationSet attitude_calibration_set(const SyntheticArray& array, std::size_t n, std::uint64_t seed,
                                        double temperature_c, AttitudeCoverage coverage) {
  Rng rng(seed);
  CalibrationSet set(array.size());
  set.lsb_per_ut = array.lsb_per_tesla() * 1e-6;
  set.full_scale_ut = full_scale(array.range) * 1e6;
  set.temperature_c = temperature_c;
  while (set.readings() < n) {
    // A uniform random rotation (a normalised 4-vector of normals is a uniform unit quaternion).
    const Eigen::Matrix3d q =
        Eigen::Quaterniond(rng.normal(), rng.normal(), rng.normal(), rng.normal()).normalized().toRotationMatrix();
    if (coverage == AttitudeCoverage::kUpperHemisphere && q(2, 2) <= 0.0) continue;  // z axis down: not on this bench
    SceneState state;
    state.background = q.transpose() * kDefaultEarthField;
    const SyntheticFrame f = array.sample(state, rng, set.readings());
    set.add(f.counts, f.saturated);
  }
  return set;
}

std::string simulated_device_id(std::uint64_t seed, double noise_ut, double rate_hz, const SensorArray& array) {
  return fmt::format("magtrack-sim seed {} noise-uT {} rate-hz {} array '{}' K={}", seed, noise_ut, rate_hz,
                     array.name, array.size());
}

std::optional<std::uint64_t> simulated_device_seed(std::string_view id) {
  constexpr std::string_view prefix = "magtrack-sim seed ";
  if (!id.starts_with(prefix)) return std::nullopt;
  id.remove_prefix(prefix.size());
  std::uint64_t seed = 0;
  const auto [end, ec] = std::from_chars(id.data(), id.data() + id.size(), seed);
  if (ec != std::errc{} || end == id.data()) return std::nullopt;
  return seed;
}

SimulatedWire::SimulatedWire(const SensorArray& geometry, std::string_view scene, std::uint64_t seed,
                             double noise_ut, double rate_hz, double corrupt, double temperature_c,
                             const MagnetShape& magnet)
    : geometry_(geometry),
      stream_(make_device(geometry, seed, noise_ut, temperature_c), with_magnet(scene_by_name(scene), magnet),
              derive_seed(seed, 1), rate_hz),
      rate_hz_(rate_hz),
      corrupt_(corrupt),
      chunk_rng_(derive_seed(seed, 2)),
      corrupt_rng_(derive_seed(seed, 3)) {
  if (geometry.size() > wire::kMaxSensors)
    throw Error(fmt::format("the array has {} sensors, the wire format carries at most {}", geometry.size(),
                            wire::kMaxSensors));
  chunk_size_ = next_chunk_size();
}

SyntheticArray SimulatedWire::array_at_reference() const {
  SyntheticArray a = stream_.array();
  a.temperature_c = kReferenceTemperatureC;
  return a;
}

std::size_t SimulatedWire::next_chunk_size() { return static_cast<std::size_t>(1 + chunk_rng_.next_u64() % 128); }

SyntheticFrame SimulatedWire::next_frame() {
  SyntheticFrame f = stream_.next();
  const RawFrame raw = to_raw_frame(f, geometry_);
  const std::size_t n = wire::encode_frame(raw.wire_seq, raw.counts.data(), raw.num_sensors, bytes_.data(), bytes_.size());
  if (n == 0) throw Error(fmt::format("frame {}: the wire encoder refused it (internal error)", frames_), ErrorKind::kUnavailable);
  if (corrupt_ > 0.0 && corrupt_rng_.uniform() < corrupt_) {
    const std::size_t at = static_cast<std::size_t>(corrupt_rng_.next_u64() % (n - 1));  // never the terminator
    bytes_[at] = static_cast<std::uint8_t>(bytes_[at] ^ (1u << (corrupt_rng_.next_u64() % 8)));
  }
  pending_.insert(pending_.end(), bytes_.begin(), bytes_.begin() + static_cast<std::ptrdiff_t>(n));
  ++frames_;
  return f;
}

}  // namespace magtrack::sim
