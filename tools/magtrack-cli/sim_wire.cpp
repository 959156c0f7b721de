#include "sim_wire.hpp"

#include <fmt/format.h>

#include <cmath>

#include "track.hpp"

namespace magtrack::cli {
namespace {

// Independent seeds for the separate random streams of one run (splitmix64 of seed and stream number).
std::uint64_t derive_seed(std::uint64_t seed, std::uint64_t stream) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ull * (stream + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

sim::SyntheticArray make_device(const SensorArray& geometry, std::uint64_t seed, double noise_ut, double temperature_c) {
  // Random non-idealities from the seed; white noise from a derived seed (SyntheticStream).
  sim::SyntheticArray device = sim::SyntheticArray::with_random_errors(geometry, seed);
  device.noise_sigma = Eigen::Vector3d::Constant(noise_ut * 1e-6);
  if (std::isfinite(temperature_c)) device.temperature_c = temperature_c;
  return device;
}

}  // namespace

sim::Scene make_scene(const std::string& name) {
  if (name == "circle") return sim::Scene::paper_circle();
  if (name == "rotating") return sim::Scene::paper_rotating();
  if (name == "zsweep") return sim::Scene::paper_z_sweep();
  if (name == "static") {
    // The magnet held still off the axis, tilted, in the default background.
    Dipole d;
    d.position = Eigen::Vector3d(5e-3, -4e-3, 30e-3);
    d.moment = Eigen::Vector3d(1.0, 0.5, 0.8).normalized() * sim::default_magnet_moment();
    sim::Scene s;
    s.magnets.push_back({sim::MagnetTrajectory::fixed(d), sim::MagnetShape::point_dipole()});
    s.background = sim::BackgroundField::constant();
    return s;
  }
  throw UsageError(fmt::format("--scene {}: unknown scene; use circle, static, zsweep or rotating", name));
}

SimulatedWire::SimulatedWire(const SensorArray& geometry, const std::string& scene, std::uint64_t seed,
                             double noise_ut, double rate_hz, double corrupt, double temperature_c)
    : geometry_(geometry),
      stream_(make_device(geometry, seed, noise_ut, temperature_c), make_scene(scene), derive_seed(seed, 1), rate_hz),
      corrupt_(corrupt),
      chunk_rng_(derive_seed(seed, 2)),
      corrupt_rng_(derive_seed(seed, 3)) {
  if (geometry.size() > wire::kMaxSensors)
    throw UsageError(fmt::format("--array: {} sensors, the wire format carries at most {}", geometry.size(),
                                 wire::kMaxSensors));
  chunk_size_ = next_chunk_size();
}

sim::SyntheticArray SimulatedWire::array_at_reference() const {
  sim::SyntheticArray a = stream_.array();
  a.temperature_c = sim::kReferenceTemperatureC;
  return a;
}

std::size_t SimulatedWire::next_chunk_size() { return static_cast<std::size_t>(1 + chunk_rng_.next_u64() % 128); }

sim::SyntheticFrame SimulatedWire::next_frame() {
  sim::SyntheticFrame f = stream_.next();
  const RawFrame raw = sim::to_raw_frame(f, geometry_);
  const std::size_t n = wire::encode_frame(raw.wire_seq, raw.counts.data(), raw.sensors, bytes_.data(), bytes_.size());
  if (n == 0) throw RuntimeFailure(fmt::format("frame {}: the wire encoder refused it (internal error)", frames_));
  if (corrupt_ > 0.0 && corrupt_rng_.uniform() < corrupt_) {
    const std::size_t at = static_cast<std::size_t>(corrupt_rng_.next_u64() % (n - 1));  // never the terminator
    bytes_[at] = static_cast<std::uint8_t>(bytes_[at] ^ (1u << (corrupt_rng_.next_u64() % 8)));
  }
  pending_.insert(pending_.end(), bytes_.begin(), bytes_.begin() + static_cast<std::ptrdiff_t>(n));
  ++frames_;
  return f;
}

}  // namespace magtrack::cli
