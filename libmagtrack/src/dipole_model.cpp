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
  const Eigen::Vector3d d = sensor - dipole.position;
  const Eigen::Vector3d& m = dipole.moment;
  const double inv_r = 1.0 / d.norm();
  const double inv_r3 = inv_r * inv_r * inv_r;
  const double inv_r5 = inv_r3 * inv_r * inv_r;
  const double inv_r7 = inv_r5 * inv_r * inv_r;
  const double md = m.dot(d);
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();
  DipoleFieldJacobian j;
  j.field = kMu0Over4Pi * (3.0 * md * inv_r5 * d - inv_r3 * m);
  j.d_moment = kMu0Over4Pi * (3.0 * inv_r5 * d * d.transpose() - inv_r3 * I);
  // dB/dd = c [3 (d m^T + (m.d) I + m d^T) / r^5 - 15 (m.d) d d^T / r^7]; the magnet moves opposite to d.
  const Eigen::Matrix3d dB_dd =
      kMu0Over4Pi * (3.0 * inv_r5 * (d * m.transpose() + md * I + m * d.transpose()) -
                     15.0 * md * inv_r7 * d * d.transpose());
  j.d_position = -dB_dd;
  return j;
}

}  // namespace magtrack
