// Shared helpers for the fit and tracker tests: noisy field frames straight from the forward model.
#pragma once

#include <magtrack/dipole_fit.hpp>
#include <magtrack/geometry.hpp>

#include <random>

namespace magtrack::testing {

// The paper's static test case (Section 11): magnet on the array axis at z = 27 mm, the default
// 2 mm x 0.5 mm NdFeB disc (|m| ~ 1.6e-3 A m^2) lying along +x, in a 48 uT background.
inline DipoleState paper_static_truth(double z = 27e-3) {
  DipoleState s;
  s.num_dipoles = 1;
  s.dipoles[0].position = Eigen::Vector3d(0.0, 0.0, z);
  s.dipoles[0].moment = Eigen::Vector3d(1.6e-3, 0.0, 0.0);
  s.background = Eigen::Vector3d(20e-6, -5e-6, -43e-6);
  return s;
}

// A direction uniform on the sphere (normalised Gaussian draw).
inline Eigen::Vector3d random_unit(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Eigen::Vector3d v;
  do {
    v = Eigen::Vector3d(n(rng), n(rng), n(rng));
  } while (v.norm() < 1e-6);
  return v.normalized();
}

// model field of `truth` plus white Gaussian noise of `sigma` per axis.
inline void noisy_frame(const DipoleFit& fit, const DipoleState& truth, double sigma, std::mt19937_64& rng,
                        FieldFrame* frame) {
  fit.predict(truth, frame);
  std::normal_distribution<double> n(0.0, sigma);
  for (Eigen::Index k = 0; k < frame->field.cols(); ++k)
    for (int i = 0; i < 3; ++i) frame->field(i, k) += n(rng);
}

inline DipoleState perturbed(const DipoleState& s, double dpos, double dmom_rel, double dbg) {
  DipoleState p = s;
  for (int j = 0; j < s.num_dipoles; ++j) {
    p.dipoles[static_cast<std::size_t>(j)].position += Eigen::Vector3d(dpos, -0.7 * dpos, 0.5 * dpos);
    p.dipoles[static_cast<std::size_t>(j)].moment *= (1.0 + dmom_rel);
    p.dipoles[static_cast<std::size_t>(j)].moment +=
        Eigen::Vector3d(0.0, 0.2, -0.1) * dmom_rel * s.dipoles[static_cast<std::size_t>(j)].moment.norm();
  }
  p.background += Eigen::Vector3d(dbg, dbg, -dbg);
  return p;
}

}  // namespace magtrack::testing
