// Shared helper for the calibration file and magtrack-calibrate tests: a synthetic calibration recording
// from the synthetic sensor model, as the firmware's recorder would take it (the library's
// sim::attitude_calibration_set, magtrack/sim_device.hpp), and the bench mistake of issue 17: the board
// turned through the upper hemisphere only.
#pragma once

#include <Eigen/Geometry>

#include <cstddef>
#include <cstdint>

#include <magtrack/calibration.hpp>
#include <magtrack/sim_device.hpp>

namespace magtrack::testing {

inline CalibrationSet random_attitude_set(const sim::SyntheticArray& array, std::size_t n, std::uint64_t rng_seed,
                                          double temperature_c) {
  return sim::attitude_calibration_set(array, n, rng_seed, temperature_c);
}

// n random attitudes with the board's z axis pointing up (uniform over that half of the attitudes), in
// the default earth field, at the array's temperature; saturation flags as the device gives them.
inline CalibrationSet upper_hemisphere_set(const sim::SyntheticArray& array, std::size_t n, std::uint64_t rng_seed) {
  sim::Rng rng(rng_seed);
  CalibrationSet set(array.size());
  set.lsb_per_ut = array.lsb_per_tesla() * 1e-6;
  set.full_scale_ut = sim::full_scale(array.range) * 1e6;
  set.temperature_c = array.temperature_c;
  while (set.readings() < n) {
    const Eigen::Matrix3d q =
        Eigen::Quaterniond(rng.normal(), rng.normal(), rng.normal(), rng.normal()).normalized().toRotationMatrix();
    if (q(2, 2) <= 0.0) continue;  // the board's z axis points down: not on this bench
    sim::SceneState state;
    state.background = q.transpose() * sim::kDefaultEarthField;
    const sim::SyntheticFrame f = array.sample(state, rng, set.readings());
    set.add(f.counts, f.saturated);
  }
  return set;
}

}  // namespace magtrack::testing
