// Shared helper for the calibration file and magtrack-calibrate tests: a synthetic calibration recording
// from the synthetic sensor model, as the firmware's recorder would take it (the library's
// sim::attitude_calibration_set, magtrack/sim_device.hpp).
#pragma once

#include <cstddef>
#include <cstdint>

#include <magtrack/calibration.hpp>
#include <magtrack/sim_device.hpp>

namespace magtrack::testing {

inline CalibrationSet random_attitude_set(const sim::SyntheticArray& array, std::size_t n, std::uint64_t rng_seed,
                                          double temperature_c) {
  return sim::attitude_calibration_set(array, n, rng_seed, temperature_c);
}

}  // namespace magtrack::testing
