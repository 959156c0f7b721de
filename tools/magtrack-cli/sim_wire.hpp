// The simulated device on the wire, for `track --simulate` and `record --simulate`: the synthetic array
// (sensor errors from the seed) samples a scene, every frame is encoded with the wire codec (optionally
// with one flipped bit), and the byte stream is cut into chunks of 1..128 bytes (seeded) like USB packets.
#pragma once

#include <array>
#include <cstdint>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include <magtrack/geometry.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/wire.hpp>

namespace magtrack::cli {

sim::Scene make_scene(const std::string& name);  // circle | static | zsweep | rotating; else UsageError

class SimulatedWire {
 public:
  // temperature_c: the board's temperature (NaN: the simulator's reference temperature).
  SimulatedWire(const SensorArray& geometry, const std::string& scene, std::uint64_t seed, double noise_ut,
                double rate_hz, double corrupt, double temperature_c = std::numeric_limits<double>::quiet_NaN());

  // Samples the next frame and appends its wire bytes to the stream; returns it (with the truth).
  sim::SyntheticFrame next_frame();
  // Calls chunk(std::span<const std::uint8_t>) for every whole chunk of the stream so far; with `all`,
  // also for the rest.
  template <class F>
  void take_chunks(F&& chunk, bool all = false) {
    std::size_t pos = 0;
    while (pending_.size() - pos >= chunk_size_) {
      chunk(std::span<const std::uint8_t>(pending_.data() + pos, chunk_size_));
      pos += chunk_size_;
      chunk_size_ = next_chunk_size();
    }
    if (all && pos < pending_.size()) {
      chunk(std::span<const std::uint8_t>(pending_.data() + pos, pending_.size() - pos));
      pos = pending_.size();
    }
    pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(pos));
  }

  const sim::SyntheticArray& array() const { return stream_.array(); }
  // The same array at the reference temperature (where a calibration would have been taken).
  sim::SyntheticArray array_at_reference() const;
  const SensorArray& geometry() const { return geometry_; }

 private:
  std::size_t next_chunk_size();

  SensorArray geometry_;
  sim::SyntheticStream stream_;
  double corrupt_;
  sim::Rng chunk_rng_;
  sim::Rng corrupt_rng_;
  std::size_t chunk_size_ = 1;
  std::vector<std::uint8_t> pending_;
  std::array<std::uint8_t, wire::frame_size(wire::kMaxSensors)> bytes_{};
  std::uint64_t frames_ = 0;
};

}  // namespace magtrack::cli
