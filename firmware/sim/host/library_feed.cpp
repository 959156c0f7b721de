#include "sim/host/library_feed.hpp"

#include <cstddef>
#include <utility>
#include <vector>

namespace magtrack::fw::sim {

LibraryFeed::LibraryFeed(std::uint64_t seed, magtrack::sim::Scene scene)
    : array_(magtrack::sim::SyntheticArray::with_random_errors(magtrack::SensorArray::paper_3_plus_5(), seed)),
      scene_(std::move(scene)),
      rng_(seed + 1) {}

LibraryFeed LibraryFeed::paper_circle(std::uint64_t seed) { return LibraryFeed(seed, magtrack::sim::Scene::paper_circle()); }

LibraryFeed LibraryFeed::tumble(std::uint64_t seed, double field_ut) {
  magtrack::sim::Scene scene;
  const Eigen::Vector3d world = magtrack::sim::kDefaultEarthField.normalized() * (field_ut * 1e-6);
  // The attitudes get their own stream (seed + 2): the sensor errors (seed) and the noise (seed + 1)
  // stay those of every other scene with this seed.
  scene.background = magtrack::sim::BackgroundField::tumbling(world, seed + 2);
  return LibraryFeed(seed, std::move(scene));
}

hw::BusMask LibraryFeed::buses() const {
  unsigned m = 0;
  for (const auto& s : array_.geometry.sensors)
    if (s.id >= 0 && s.id < static_cast<int>(hw::kMaxBuses)) m |= 1u << s.id;
  return static_cast<hw::BusMask>(m);
}

void LibraryFeed::update(std::uint32_t now_ms, drivers::ist8308::Range range, SimSensorBoard& board) {
  if (now_ms == last_ms_) return;
  last_ms_ = now_ms;
  array_.range = range == drivers::ist8308::Range::k200uT ? magtrack::sim::Range::k200uT : magtrack::sim::Range::k500uT;
  const magtrack::sim::SyntheticFrame f = array_.sample(scene_.at(static_cast<double>(now_ms) / 1000.0), rng_);
  for (std::size_t i = 0; i < array_.geometry.sensors.size(); ++i) {
    const int id = array_.geometry.sensors[i].id;
    if (id < 0 || id >= static_cast<int>(hw::kMaxBuses) || !board.sensors[static_cast<std::size_t>(id)]) continue;
    board.sensors[static_cast<std::size_t>(id)]->set_raw_counts(f.counts[3 * i], f.counts[3 * i + 1], f.counts[3 * i + 2]);
  }
}

}  // namespace magtrack::fw::sim
