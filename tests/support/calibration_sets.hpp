// Shared helper for the calibration file and magtrack-calibrate tests: a synthetic calibration recording
// from the synthetic sensor model (magtrack/sim.hpp), as the firmware's recorder would take it.
#pragma once

#include <Eigen/Geometry>

#include <cstddef>
#include <cstdint>

#include <magtrack/calibration.hpp>
#include <magtrack/sim.hpp>

namespace magtrack::testing {

// `array` (with its sensor errors) turned to n random attitudes in the default earth field
// (sim::kDefaultEarthField), its noise drawn from sim::Rng(rng_seed); the set gets the array's
// sensitivity and full scale and `temperature_c`, no ids (set them when the test needs them).
inline CalibrationSet random_attitude_set(const sim::SyntheticArray& array, std::size_t n, std::uint64_t rng_seed,
                                          double temperature_c) {
  sim::Rng rng(rng_seed);
  CalibrationSet set(array.size());
  set.lsb_per_ut = array.lsb_per_tesla() * 1e-6;
  set.full_scale_ut = sim::full_scale(array.range) * 1e6;
  set.temperature_c = temperature_c;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Matrix3d q =
        Eigen::Quaterniond(rng.normal(), rng.normal(), rng.normal(), rng.normal()).normalized().toRotationMatrix();
    sim::SceneState state;
    state.background = q.transpose() * sim::kDefaultEarthField;
    set.add(array.sample(state, rng, i).counts);
  }
  return set;
}

}  // namespace magtrack::testing
