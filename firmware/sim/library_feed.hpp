// A SensorFeed from libmagtrack's synthetic sensor model (magtrack/sim.hpp): what a real array with
// sensor errors would output, so the host side sees realistic raw counts through the real firmware.
#pragma once

#include <cstdint>

#include "magtrack/sim.hpp"
#include "sim/host_board.hpp"

namespace magtrack::fw::sim {

class LibraryFeed final : public SensorFeed {
 public:
  // The paper's 3 + 5 array with random errors from `seed`, the magnet on the Fig. 5 circle.
  explicit LibraryFeed(std::uint64_t seed);
  // Buses that carry a sensor (sensor id k on bus k).
  hw::BusMask buses() const;
  void update(std::uint32_t now_ms, drivers::ist8308::Range range, SimSensorBoard& board) override;

 private:
  magtrack::sim::SyntheticArray array_;
  magtrack::sim::Scene scene_;
  magtrack::sim::Rng rng_;
  std::uint32_t last_ms_ = 0xFFFF'FFFFu;
};

}  // namespace magtrack::fw::sim
