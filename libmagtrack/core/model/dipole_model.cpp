#include "magtrack/dipole_model.hpp"

namespace magtrack {

Eigen::Vector3d dipole_field(const Eigen::Vector3d& sensor, const Dipole& dipole) {
  const Eigen::Vector3d d = sensor - dipole.position;
  const double r2 = d.squaredNorm();
  const double inv_r = 1.0 / std::sqrt(r2);
  const double inv_r3 = inv_r * inv_r * inv_r;
  const double inv_r5 = inv_r3 * inv_r * inv_r;
  return kMu0Over4Pi * (3.0 * dipole.moment.dot(d) * inv_r5 * d - inv_r3 * dipole.moment);
}

DipoleFieldJacobian dipole_field_jacobian(const Eigen::Vector3d& sensor, const Dipole& dipole) {
  DipoleFieldJacobian j;
  Eigen::Matrix3d dB_dd;
  dipole_field_jacobian_scaled(sensor - dipole.position, dipole.moment, kMu0Over4Pi, &j.field, &dB_dd, &j.d_moment);
  j.d_position = -dB_dd;  // the magnet moves opposite to d = sensor - magnet
  return j;
}

}  // namespace magtrack
