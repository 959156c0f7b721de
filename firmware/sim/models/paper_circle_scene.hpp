// The paper's Fig. 5 scene as ideal sensors see it, freestanding (no heap, no library): the 2 mm x
// 0.5 mm NdFeB disc (a point dipole of 1.625e-3 A m^2, moment radial) on a 10 mm circle at z = 26 mm,
// one turn in 10 s from angle 0 at t = 0, over the paper's 3 + 5 array (docs/geometry.md,
// examples/paper-3x5.json: sensor id k in slot k, axes along the array's), in the laboratory background
// (0, 20, -42) uT. The same scene as libmagtrack's sim::Scene::paper_circle() on
// SensorArray::paper_3_plus_5() without sensor errors or noise (paper_circle_scene_test compares them),
// so the nominal calibration is the right one for its counts. The QEMU image's simulated IST8308s ask
// it for their field at every trigger.
#pragma once

#include <array>
#include <cstdint>

#include "sim/models/sim_ist8308.hpp"

namespace magtrack::fw::sim {

class PaperCircleScene final : public FieldSource {
 public:
  static constexpr unsigned kSensors = 8;
  static constexpr double kRadiusMm = 10.0;
  static constexpr double kHeightMm = 26.0;
  static constexpr double kPeriodS = 10.0;
  static constexpr double kMomentAm2 = 1.625e-3;  // B_r V / mu0 = 1.3 T * (pi / 4 * 2^2 * 0.5 mm^3) / mu0
  static constexpr double kBackgroundUt[3] = {0.0, 20.0, -42.0};
  static const std::array<std::array<double, 3>, kSensors> kPositionsMm;

  // The magnet at t seconds: position (mm) and moment (A m^2).
  static void magnet_at(double t_s, double position_mm[3], double moment_am2[3]);
  // Background plus dipole field (uT) at `point_mm` at t seconds.
  static void field_at(double t_s, const double point_mm[3], double out_ut[3]);

  // FieldSource: sensor `slot` (0..7) at board time now_ms; a slot without a sensor sees the background.
  void field_ut(unsigned slot, std::uint32_t now_ms, double out[3]) override;
};

// The point-dipole field (uT) at offset d_mm = point - magnet (mm) of a moment m (A m^2):
// mu0 / 4 pi (3 (m . d) d / |d|^5 - m / |d|^3), with mu0 / 4 pi = 1e-7 T m / A = 1e8 uT mm^3 / (A m^2).
void dipole_field_ut(const double d_mm[3], const double moment_am2[3], double out_ut[3]);

}  // namespace magtrack::fw::sim
