// ExactCalibration: raw counts -> tesla in the array frame with the simulator's own calibration.
//
// STAND-IN. A real device is calibrated by measurement (paper Eq. 2 and 3); until libmagtrack has that
// calibration (issue 4), `track --simulate` converts the counts with the exact values the simulator used
// to make them (sim::SyntheticArray::T, O, R), so the decode -> calibrate -> fit path runs end to end:
//
//     B_k = R_k T_k (V_k - O_k)                       tesla, array frame
//
// It is only possible for a simulated array, and it is replaced by the library calibration as soon as
// that exists (the tool then calls Calibration::apply instead).
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstddef>
#include <vector>

#include <magtrack/field_frame.hpp>
#include <magtrack/raw_frame.hpp>
#include <magtrack/sim.hpp>

namespace magtrack::cli {

class ExactCalibration {
 public:
  // Takes the calibration of every sensor of `array` at its current temperature.
  explicit ExactCalibration(const sim::SyntheticArray& array);

  // Converts `raw` into `out` (resized to the array when needed; column k = sensor k of the array). The
  // raw frame's columns are matched to array sensors through its sensor map (slot = sensor id). A sensor
  // that the frame does not carry, or with an axis at full scale or at the 14-bit limit, gets valid = 0.
  // Returns the number of valid sensors.
  std::size_t apply(const RawFrame& raw, FieldFrame* out) const;

  std::size_t size() const { return sensors_.size(); }

 private:
  struct Sensor {
    int id = 0;
    Eigen::Matrix3d rt = Eigen::Matrix3d::Identity();  // R T: counts (offset removed) -> tesla, array frame
    Eigen::Vector3d offset = Eigen::Vector3d::Zero();  // O, counts
    Eigen::Vector3d clip = Eigen::Vector3d::Zero();    // |V - O| at or beyond this (counts) means clipped
  };
  std::vector<Sensor> sensors_;
  std::array<int, RawFrame::kMaxSensors> index_of_slot_{};  // array index of slot, -1 when none
};

}  // namespace magtrack::cli
