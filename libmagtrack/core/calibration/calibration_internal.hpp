// Internal: the pieces of the calibration that more than one of its translation units uses: the
// saturation rule, the closed-form starts (algebraic ellipsoid fit, Kabsch/Wahba), the quality figures
// (sphere coverage, condition) and the consistency test (Eq. 4). The stages that use them:
// calibration.cpp (calibrate()), calibration_apply.cpp (apply()), calibration_report.cpp (the texts,
// the checks, consistency()).
#pragma once

#include <Eigen/Core>

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <numbers>
#include <string>
#include <vector>

#include "magtrack/calibration.hpp"

namespace magtrack::calibration_detail {

inline constexpr double kRadToDeg = 180.0 / std::numbers::pi;
inline constexpr double kSaturationFraction = 0.98;  // |count| >= this * full scale: saturated
inline constexpr std::size_t kMinFitReadings = 10;   // 9 parameters per ellipsoid, plus one

// A count at the sensor's limits (the 14-bit range) or beyond `limit` (counts) is saturated.
inline bool count_saturated(int c, double limit) {
  return c <= -8192 || c >= 8191 || std::abs(static_cast<double>(c)) >= limit;
}

struct EllipsoidStart {
  bool ok = false;
  std::string why;
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();  // counts
  Eigen::Matrix3d unit_t = Eigen::Matrix3d::Identity();  // lower-triangular, maps the ellipsoid to the unit sphere
};

// Algebraic fit of x^T A x + 2 g^T x + c = 0 to one sensor's raw readings v (counts, 3 x N): the start
// of stage 1 (offset, and the lower-triangular T mapping the ellipsoid onto the unit sphere).
EllipsoidStart algebraic_ellipsoid(const Eigen::Matrix3Xd& v);

// The cell of unit vector u among `bands` bands of equal height in z times 2 `bands` sectors in azimuth
// (equal-area cells), as band * 2 * bands + sector.
std::size_t sphere_cell(const Eigen::Vector3d& u, int bands);
// The fraction of those cells that the directions of the columns of b visit.
double sphere_coverage(const Eigen::Matrix3Xd& b, int bands);
// Condition number of the column-scaled Jacobian of r = B0 - |T (V - O)| in (O, lower T).
double fit_condition(const Eigen::Matrix3Xd& v, const Eigen::Vector3d& o, const Eigen::Matrix3d& t);
// The rotation nearest h (SVD, determinant +1): the Kabsch / Wahba solution.
Eigen::Matrix3d kabsch(const Eigen::Matrix3d& h);
// Z-Y-X Euler angles of rotation r (degrees: roll, pitch, yaw).
Eigen::Vector3d euler_zyx_deg(const Eigen::Matrix3d& r);

// Eq. 4 over per-sensor fields (3 x N each, uT, common frame) and their valid flags (N x K): each sensor's
// rms distance from the per-reading median of the others, the alert threshold, the message.
void consistency_core(const std::vector<Eigen::Matrix3Xd>& fields, const std::vector<std::uint8_t>& valid,
                      std::size_t readings, const CalibrationOptions& options, ConsistencyReport& rep);

}  // namespace magtrack::calibration_detail
