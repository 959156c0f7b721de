// A calibrated reading of the whole array: one field vector per sensor, in tesla, in the array frame.
#pragma once

#include "magtrack/export.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <limits>
#include <vector>

namespace magtrack {

struct MAGTRACK_EXPORT FieldFrame {
  std::uint64_t sequence = 0;  // unwrapped frame counter
  double time = 0.0;           // s, host receive time (or scene time for synthetic frames)
  // Column k is sensor k of the SensorArray (same order), tesla. Sized once, reused frame after frame.
  Eigen::Matrix3Xd field;
  // valid[k] == 0: sensor k is missing, saturated or excluded in this frame; the fit ignores it.
  std::vector<std::uint8_t> valid;
  // Temperature of the array when the frame was taken, degC (NaN when unknown).
  double temperature_c = std::numeric_limits<double>::quiet_NaN();

  FieldFrame() = default;
  explicit FieldFrame(std::size_t sensors)
      : field(Eigen::Matrix3Xd::Zero(3, static_cast<Eigen::Index>(sensors))), valid(sensors, 1) {}
  std::size_t size() const { return valid.size(); }
  void resize(std::size_t sensors) {
    field.resize(3, static_cast<Eigen::Index>(sensors));
    valid.assign(sensors, 1);
  }
};

}  // namespace magtrack
