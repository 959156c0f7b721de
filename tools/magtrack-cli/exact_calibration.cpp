#include "exact_calibration.hpp"

#include <fmt/format.h>

#include <charconv>
#include <cmath>

namespace magtrack::cli {

Calibration exact_calibration(const sim::SyntheticArray& array) {
  Calibration c;
  c.lsb_per_ut = array.lsb_per_tesla() * 1e-6;
  c.full_scale_ut = sim::full_scale(array.range) * 1e6;
  c.temperature_c = array.temperature_c;
  c.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
  c.accepted = true;
  // The calibration file's convention: R_k maps sensor k onto sensor 0 (R_0 = I), and the reference
  // orientation maps sensor 0 onto the array frame, so F R_k T_k = R(k) T(k).
  const Eigen::Matrix3d r0 = array.R(0);
  c.reference_orientation = r0;
  c.sensors.resize(array.size());
  for (std::size_t k = 0; k < array.size(); ++k) {
    SensorCalibration& s = c.sensors[k];
    s.offset = array.O(k);
    s.T = array.T(k);
    s.R = k == 0 ? Eigen::Matrix3d::Identity() : Eigen::Matrix3d(r0.transpose() * array.R(k));
    s.accepted = true;
    c.ids.push_back(array.geometry.sensors[k].id);
  }
  c.summary = "exact calibration of the simulated array (the simulator's own sensor errors)";
  return c;
}

std::string simulated_device_id(std::uint64_t seed, double noise_ut, double rate_hz, const SensorArray& array) {
  return fmt::format("magtrack-sim seed {} noise-uT {} rate-hz {} array '{}' K={}", seed, noise_ut, rate_hz,
                     array.name, array.size());
}

std::optional<std::uint64_t> simulated_device_seed(std::string_view id) {
  constexpr std::string_view prefix = "magtrack-sim seed ";
  if (!id.starts_with(prefix)) return std::nullopt;
  id.remove_prefix(prefix.size());
  std::uint64_t seed = 0;
  const auto [end, ec] = std::from_chars(id.data(), id.data() + id.size(), seed);
  if (ec != std::errc{} || end == id.data()) return std::nullopt;
  return seed;
}

Calibration nominal_calibration(const SensorArray& array, double lsb_per_ut, double full_scale_ut) {
  Calibration c;
  c.lsb_per_ut = lsb_per_ut;
  c.full_scale_ut = full_scale_ut;
  c.accepted = true;
  c.sensors.resize(array.size());
  for (std::size_t k = 0; k < array.size(); ++k) {
    SensorCalibration& s = c.sensors[k];
    s.T = Eigen::Matrix3d::Identity() * (1e-6 / lsb_per_ut);
    s.R = array.sensors[k].orientation;
    s.accepted = true;
    c.ids.push_back(array.sensors[k].id);
  }
  c.summary = "nominal calibration (datasheet sensitivity, no offsets, nominal orientations)";
  return c;
}

}  // namespace magtrack::cli
