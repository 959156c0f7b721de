#include "sim/models/paper_circle_scene.hpp"

#include <cmath>

namespace magtrack::fw::sim {
namespace {
constexpr double kTwoPi = 6.283185307179586;
constexpr double kMu0Over4PiUtMm3PerAm2 = 1e8;  // 1e-7 T m / A in uT mm^3 / (A m^2)
// The A board's sensors on a 12 mm circle at 90, 210 and 330 degrees: 12 cos 30 degrees.
constexpr double kA = 10.392304845413264;
}  // namespace

const std::array<std::array<double, 3>, PaperCircleScene::kSensors> PaperCircleScene::kPositionsMm = {{
    {0.0, 12.0, 0.0}, {-kA, -6.0, 0.0}, {kA, -6.0, 0.0},                                   // A0 A1 A2
    {0.0, 0.0, 16.0}, {12.0, 0.0, 16.0}, {0.0, 12.0, 16.0}, {-12.0, 0.0, 16.0}, {0.0, -12.0, 16.0}}};  // B0..B4

void dipole_field_ut(const double d_mm[3], const double moment_am2[3], double out_ut[3]) {
  const double r2 = d_mm[0] * d_mm[0] + d_mm[1] * d_mm[1] + d_mm[2] * d_mm[2];
  const double inv_r = 1.0 / std::sqrt(r2);
  const double inv_r3 = inv_r * inv_r * inv_r;
  const double inv_r5 = inv_r3 * inv_r * inv_r;
  const double m_dot_d = moment_am2[0] * d_mm[0] + moment_am2[1] * d_mm[1] + moment_am2[2] * d_mm[2];
  for (int i = 0; i < 3; ++i)
    out_ut[i] = kMu0Over4PiUtMm3PerAm2 * (3.0 * m_dot_d * inv_r5 * d_mm[i] - inv_r3 * moment_am2[i]);
}

void PaperCircleScene::magnet_at(double t_s, double position_mm[3], double moment_am2[3]) {
  const double a = kTwoPi * t_s / kPeriodS;
  const double c = std::cos(a), s = std::sin(a);
  position_mm[0] = kRadiusMm * c;
  position_mm[1] = kRadiusMm * s;
  position_mm[2] = kHeightMm;
  moment_am2[0] = kMomentAm2 * c;  // radial: pointing away from the axis
  moment_am2[1] = kMomentAm2 * s;
  moment_am2[2] = 0.0;
}

void PaperCircleScene::field_at(double t_s, const double point_mm[3], double out_ut[3]) {
  double p[3], m[3], d[3], b[3];
  magnet_at(t_s, p, m);
  for (int i = 0; i < 3; ++i) d[i] = point_mm[i] - p[i];
  dipole_field_ut(d, m, b);
  for (int i = 0; i < 3; ++i) out_ut[i] = kBackgroundUt[i] + b[i];
}

void PaperCircleScene::field_ut(unsigned slot, std::uint32_t now_ms, double out[3]) {
  if (slot >= kSensors) {
    for (int i = 0; i < 3; ++i) out[i] = kBackgroundUt[i];
    return;
  }
  field_at(static_cast<double>(now_ms) * 1e-3, kPositionsMm[slot].data(), out);
}

}  // namespace magtrack::fw::sim
