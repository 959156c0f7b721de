// The simulator's own calibration as a library Calibration (calibration.hpp).
//
// A simulated array (sim::SyntheticArray) makes its counts from known offsets, gains, non-orthogonality
// and mounting rotations; its exact calibration is B_k = R_k T_k (V_k - O_k) with the T, O, R of the
// error model (sim.hpp), at the array's temperature. `track --simulate`, and `track` of a recording made
// from the simulator (`record --simulate`, device id "magtrack-sim seed S ..."), convert counts with it,
// through Calibration::apply like a measured calibration; a real device uses a measured calibration
// (paper Eqs. 2 and 3; magtrack-calibrate).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

#include <magtrack/calibration.hpp>
#include <magtrack/geometry.hpp>
#include <magtrack/sim.hpp>

namespace magtrack::cli {

// Every sensor accepted, ids = the array's sensor ids, output in the array frame.
Calibration exact_calibration(const sim::SyntheticArray& array);

// The identity a simulated device reports (the recording's device_id): it names what fixes its sensor
// errors, so its exact calibration can be rebuilt from a recording.
std::string simulated_device_id(std::uint64_t seed, double noise_ut, double rate_hz, const SensorArray& array);
// The seed named by such an identity, or nothing for another device.
std::optional<std::uint64_t> simulated_device_seed(std::string_view device_id);

// A calibration with the nominal sensitivity, zero offsets and the array's nominal orientations: the
// fallback when nothing better is known (errors of a few % and some uT; say so to the user).
Calibration nominal_calibration(const SensorArray& array, double lsb_per_ut = 6.6, double full_scale_ut = 500.0);

}  // namespace magtrack::cli
