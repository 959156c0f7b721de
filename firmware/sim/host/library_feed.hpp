// A SensorFeed from libmagtrack's synthetic sensor model (magtrack/sim.hpp): what a real array with
// sensor errors would output, so the host side sees realistic raw counts through the real firmware.
#pragma once

#include <cstdint>

#include "magtrack/sim.hpp"
#include "sim/host/host_board.hpp"

namespace magtrack::fw::sim {

class LibraryFeed final : public SensorFeed {
 public:
  // The paper's 3 + 5 array with random errors from `seed` (the same errors whatever the scene, so a
  // calibration taken in one scene is right for the others), noise from `seed + 1`, seeing `scene`.
  LibraryFeed(std::uint64_t seed, magtrack::sim::Scene scene);
  // Paper Fig. 5: the magnet on its 10 mm circle at z = 26 mm over the still array.
  static LibraryFeed paper_circle(std::uint64_t seed);
  // No magnet; the array tumbled through random attitudes (from `seed`) in a homogeneous field of
  // `field_ut` along the default earth field's direction: a calibration by hand (docs/calibration.md).
  static LibraryFeed tumble(std::uint64_t seed, double field_ut);

  // Buses that carry a sensor (sensor id k on bus k).
  hw::BusMask buses() const;
  const magtrack::sim::SyntheticArray& array() const { return array_; }
  void update(std::uint32_t now_ms, drivers::ist8308::Range range, SimSensorBoard& board) override;
  // The sensors' offsets and gains drift with the board's temperature (sim.hpp's model: 0.023 %/C gains,
  // 27 nT/C offsets per axis, each sensor its own); without a thermometer they stay at 25 C.
  void set_temperature_c(double temperature_c) override { array_.temperature_c = temperature_c; }

 private:
  magtrack::sim::SyntheticArray array_;
  magtrack::sim::Scene scene_;
  magtrack::sim::Rng rng_;
  std::uint32_t last_ms_ = 0xFFFF'FFFFu;
};

}  // namespace magtrack::fw::sim
