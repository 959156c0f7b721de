// Sensor array geometry: where each 3-axis sensor sits and how it is turned, in the array frame.
//
// The array frame is the project's common frame (docs/geometry.md): x, y in the plane of the reference
// board, z towards the magnet's side; units are metres. `orientation` maps a vector from the sensor's own
// axes into the array frame (b_array = orientation * b_sensor); the calibration's alignment stage
// (Equation 3 of the paper) measures it, so the nominal value here is what the PCB layout says.
#pragma once

#include "magtrack/export.hpp"
#include "magtrack/files.hpp"

#include <Eigen/Core>

#include <filesystem>
#include <string>
#include <vector>

namespace magtrack {

struct MAGTRACK_EXPORT SensorPlacement {
  int id = 0;                                              // physical slot on the device (0..63)
  Eigen::Vector3d position = Eigen::Vector3d::Zero();       // m, array frame
  Eigen::Matrix3d orientation = Eigen::Matrix3d::Identity();  // sensor axes -> array frame
};

class MAGTRACK_EXPORT SensorArray {
 public:
  std::string name;
  std::vector<SensorPlacement> sensors;

  std::size_t size() const { return sensors.size(); }

  // Index of the sensor with this id, or -1.
  int index_of(int id) const;

  // False, with *error naming the offending field, for fewer than 3 sensors, duplicate or negative ids,
  // non-finite numbers, sensors closer than 0.1 mm to each other, an orientation that is not a rotation.
  bool IsValid(std::string* error = nullptr) const;
  // The same as a magtrack::Error (what the loaders and the fits' constructors throw).
  void validate() const;

  // JSON file (format in docs/geometry.md). Loading validates; errors name the field, e.g.
  // "sensors[3].position: expected 3 numbers".
  static SensorArray from_json(const std::string& text);
  static SensorArray load(const std::filesystem::path& path);
  std::string to_json() const;
  // Written whole (temporary, then renamed); an existing file only with Overwrite::kReplace.
  void save(const std::filesystem::path& path, Overwrite overwrite = Overwrite::kRefuse) const;

  // The paper's prototype (Section 11): 3 sensors on the z = 0 board, 5 on the z = 16 mm board.
  // Positions are the project's choice, documented in docs/geometry.md and examples/paper-3x5.json.
  static SensorArray paper_3_plus_5();
  // A flat nx x ny grid at `pitch` (m) in the plane z, centred on the z axis, sensors unrotated, ids
  // 0.. row by row (x fastest). With layers = 2, a second such board at z + layer_gap (ids continue).
  // The arrays of the several-magnet scenes (docs/simulation.md).
  static SensorArray grid(int nx, int ny, double pitch, double z = 0.0, int layers = 1, double layer_gap = 16e-3);
};

}  // namespace magtrack
