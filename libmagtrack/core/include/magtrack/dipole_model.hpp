// Forward model: the field of point dipoles plus a uniform background at each sensor.
//
//   B_k = sum_j mu0/(4 pi) (3 (m_j . d) d / |d|^5 - m_j / |d|^3) + B0,   d = r_k - r_j     (paper Eq. 5)
//
// SI units here (metres, A m^2, tesla). The solvers use the same formula in scaled units (mm, mA m^2,
// uT: the constant becomes 1e5) for conditioning; `dipole_field_scaled` is that kernel, written once as a
// template so Ceres autodiff can check the analytic Jacobian. Valid for |d| much larger than the magnet:
// at short range a finite magnet departs from the point dipole (see magnet_model.hpp's cylinder).
#pragma once

#include "magtrack/export.hpp"

#include <Eigen/Core>

#include <cmath>

namespace magtrack {

inline constexpr double kMu0Over4Pi = 1e-7;  // T m / A

struct MAGTRACK_EXPORT Dipole {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // m
  Eigen::Vector3d moment = Eigen::Vector3d::Zero();    // A m^2
};

// Field of one dipole at `sensor` (m), in tesla.
MAGTRACK_EXPORT Eigen::Vector3d dipole_field(const Eigen::Vector3d& sensor, const Dipole& dipole);

// Field and its derivatives with respect to the dipole position and moment (SI).
struct MAGTRACK_EXPORT DipoleFieldJacobian {
  Eigen::Vector3d field;
  Eigen::Matrix3d d_position;  // dB / dr (magnet position), T/m
  Eigen::Matrix3d d_moment;    // dB / dm, T/(A m^2)
};
MAGTRACK_EXPORT DipoleFieldJacobian dipole_field_jacobian(const Eigen::Vector3d& sensor, const Dipole& dipole);

// Scaled kernel, generic in the scalar type: d = sensor - magnet (any length unit L), m (moment unit M),
// out = c (3 (m.d) d / |d|^5 - m / |d|^3). With L = mm, M = mA m^2 and out in uT, c = 1e5.
inline constexpr double kScaledFieldConstant = 1e5;
template <typename T>
void dipole_field_scaled(const T* d, const T* m, T* out) {
  using std::sqrt;
  const T r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
  const T inv_r = T(1) / sqrt(r2);
  const T inv_r3 = inv_r * inv_r * inv_r;
  const T inv_r5 = inv_r3 * inv_r * inv_r;
  const T md = m[0] * d[0] + m[1] * d[1] + m[2] * d[2];
  const T c = T(kScaledFieldConstant);
  for (int i = 0; i < 3; ++i) out[i] = c * (T(3) * md * d[i] * inv_r5 - m[i] * inv_r3);
}

// Scaled field and its derivatives: dB/dd (d = sensor - magnet, so dB/d(magnet position) = -dB/dd)
// and dB/dm, with the same constant c as dipole_field_scaled. The solvers' hot loop uses this directly.
//   dB/dm = c (3 d d^T / r^5 - I / r^3)
//   dB/dd = c (3 (d m^T + m d^T + (m.d) I) / r^5 - 15 (m.d) d d^T / r^7)
inline void dipole_field_jacobian_scaled(const Eigen::Vector3d& d, const Eigen::Vector3d& m, double c,
                                         Eigen::Vector3d* field, Eigen::Matrix3d* dB_dd, Eigen::Matrix3d* dB_dm) {
  const double inv_r = 1.0 / d.norm();
  const double inv_r2 = inv_r * inv_r;
  const double inv_r3 = inv_r2 * inv_r;
  const double inv_r5 = inv_r3 * inv_r2;
  const double md = m.dot(d);
  *field = c * (3.0 * md * inv_r5 * d - inv_r3 * m);
  if (dB_dd != nullptr) {
    const Eigen::Matrix3d ddt = d * d.transpose();
    *dB_dd = (3.0 * c * inv_r5) * (d * m.transpose() + m * d.transpose()) +
             Eigen::Matrix3d::Identity() * (3.0 * c * inv_r5 * md) - (15.0 * c * md * inv_r5 * inv_r2) * ddt;
    *dB_dm = (3.0 * c * inv_r5) * ddt - Eigen::Matrix3d::Identity() * (c * inv_r3);
  }
}

}  // namespace magtrack
