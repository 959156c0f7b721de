// The simulated device as a whole: the scenes it can show by name, its byte stream on the wire, its
// identity, and the calibration that is exact for it.
//
// A simulated array (sim::SyntheticArray) makes its counts from known offsets, gains, non-orthogonality
// and mounting rotations (sim.hpp). Its exact calibration is B_k = R_k T_k (V_k - O_k) with the T, O, R
// of that error model at the array's temperature, expressed as a library Calibration (calibration.hpp),
// so simulated frames go through Calibration::apply exactly like a measured calibration's.
//
// The identity a simulated device reports ("magtrack-sim seed S ...") names the seed that fixes its
// sensor errors, so a recording of it can be tracked later with the same exact calibration.
#pragma once

#include "magtrack/export.hpp"

#include <array>
#include <cstdint>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/calibration.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/wire.hpp"

namespace magtrack::sim {

// The scenes by name: "circle" (paper Fig. 5), "static" (the magnet held still, tilted, off axis),
// "zsweep" (Fig. 7), "rotating" (Fig. 6), "fast-circle" (Fig. 5's circle at 2 turns per second),
// "two-magnets" and "three-magnets" (Scene::two_magnets, three_magnets: crossing paths). Throws
// magtrack::Error (kInvalidInput) naming the known ones.
MAGTRACK_EXPORT Scene scene_by_name(std::string_view name);
// The array a scene is simulated on when none is given: the paper's 3 + 5 array for the one-magnet
// scenes, two 4 x 4 boards at 15 mm pitch, 16 mm apart (SensorArray::grid(4, 4, 15 mm, 0, 2): 32
// sensors, the paper's two-board layout grown) for two-magnets and three-magnets.
MAGTRACK_EXPORT SensorArray scene_array(std::string_view name);
// The names scene_by_name() knows, in that order.
MAGTRACK_EXPORT std::span<const std::string_view> scene_names() noexcept;

// The exact calibration of `array` at its current temperature: every sensor accepted, ids = the
// array's sensor ids, output in the array frame.
MAGTRACK_EXPORT Calibration exact_calibration(const SyntheticArray& array);

// The identity of a simulated device: names the seed (and the rest of its settings).
MAGTRACK_EXPORT std::string simulated_device_id(std::uint64_t seed, double noise_ut, double rate_hz, const SensorArray& array);
// The seed named by such an identity, or nothing for another device.
MAGTRACK_EXPORT std::optional<std::uint64_t> simulated_device_seed(std::string_view device_id);

// Which attitudes a simulated calibration acquisition visits.
enum class AttitudeCoverage {
  kWholeSphere,     // uniform over all attitudes (the paper's tumble)
  kUpperHemisphere  // the board's z axis up only: the bench mistake that leaves the fit ill-conditioned
};

// A calibration acquisition of `array` (with its sensor errors): the board turned to n random attitudes
// (uniform over `coverage`) in the default earth field (kDefaultEarthField), noise from Rng(seed); the
// set has the array's sensitivity and full scale, `temperature_c` and the readings' saturation flags,
// no ids (a caller sets them when it needs them). The one builder of synthetic calibration sets: the
// tests, the benchmarks, the tools and Python use it.
MAGTRACK_EXPORT CalibrationSet attitude_calibration_set(const SyntheticArray& array, std::size_t n, std::uint64_t seed,
                                                        double temperature_c = kReferenceTemperatureC,
                                                        AttitudeCoverage coverage = AttitudeCoverage::kWholeSphere);

// The simulated device on the wire: the synthetic array (sensor errors from the seed) samples a scene,
// every frame is encoded with the wire codec (optionally with one flipped bit), and the byte stream is
// cut into chunks of 1..128 bytes (seeded) like USB packets.
class MAGTRACK_EXPORT SimulatedWire {
 public:
  // temperature_c: the board's temperature (NaN: the simulator's reference temperature). Throws
  // magtrack::Error for an unknown scene or an array the wire format cannot carry.
  // magnet: the field model of the scene's magnets (the scenes' own: the point dipole).
  SimulatedWire(const SensorArray& geometry, std::string_view scene, std::uint64_t seed, double noise_ut,
                double rate_hz, double corrupt, double temperature_c = std::numeric_limits<double>::quiet_NaN(),
                const MagnetShape& magnet = MagnetShape::point_dipole());

  // Samples the next frame and appends its wire bytes to the stream; returns it (with the truth).
  SyntheticFrame next_frame();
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

  const SyntheticArray& array() const { return stream_.array(); }
  // The same array at the reference temperature (where a calibration would have been taken).
  SyntheticArray array_at_reference() const;
  const SensorArray& geometry() const { return geometry_; }
  double rate_hz() const { return rate_hz_; }
  std::uint64_t frames() const { return frames_; }

 private:
  std::size_t next_chunk_size();

  SensorArray geometry_;
  SyntheticStream stream_;
  double rate_hz_;
  double corrupt_;
  Rng chunk_rng_;
  Rng corrupt_rng_;
  std::size_t chunk_size_ = 1;
  std::vector<std::uint8_t> pending_;
  std::array<std::uint8_t, wire::frame_size(wire::kMaxSensors)> bytes_{};
  std::uint64_t frames_ = 0;
};

}  // namespace magtrack::sim
