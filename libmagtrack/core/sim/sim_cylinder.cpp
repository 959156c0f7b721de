// Field of a finite cylinder magnet, uniformly magnetised along its axis, by face-charge quadrature.
//
// Outside the magnet B = mu0 H, and H is the field of the magnetic surface charges sigma = M . n on the two
// end faces (the side has M . n = 0):  B(p) = mu0/(4 pi) M [ int_top - int_bottom ] (p - q) / |p - q|^3 dA.
// Each face integral is Gauss-Legendre in the radius and the (spectrally accurate, periodic) trapezoid
// rule in the angle.
#include <Eigen/Geometry>

#include <cmath>
#include <numbers>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/sim.hpp"

namespace magtrack::sim {
namespace {

// Gauss-Legendre nodes and weights on [-1, 1] (Newton iteration on P_n).
void gauss_legendre(int n, std::vector<double>& x, std::vector<double>& w) {
  const auto un = static_cast<std::size_t>(n);
  x.assign(un, 0.0);
  w.assign(un, 0.0);
  for (int i = 0; i < n; ++i) {
    double z = std::cos(std::numbers::pi * (i + 0.75) / (n + 0.5));
    double dp = 1.0;
    for (int iter = 0; iter < 100; ++iter) {
      double p0 = 1.0, p1 = z;
      for (int k = 2; k <= n; ++k) {
        const double p2 = ((2.0 * k - 1.0) * z * p1 - (k - 1.0) * p0) / k;
        p0 = p1;
        p1 = p2;
      }
      const double pn = n == 0 ? 1.0 : (n == 1 ? z : p1);
      const double pnm1 = n == 1 ? 1.0 : p0;
      dp = n * (z * pn - pnm1) / (z * z - 1.0);
      const double dz = pn / dp;
      z -= dz;
      if (std::abs(dz) < 1e-16) break;
    }
    x[static_cast<std::size_t>(i)] = z;
    w[static_cast<std::size_t>(i)] = 2.0 / ((1.0 - z * z) * dp * dp);
  }
}

}  // namespace

Eigen::Vector3d cylinder_field(const Eigen::Vector3d& point, const Dipole& magnet, double diameter, double thickness,
                               int radial_nodes, int angular_nodes) {
  if (!(diameter > 0.0) || !(thickness > 0.0)) throw Error("cylinder_field: diameter and thickness must be positive");
  if (radial_nodes < 1 || angular_nodes < 3) throw Error("cylinder_field: need radial_nodes >= 1, angular_nodes >= 3");
  const double m = magnet.moment.norm();
  if (m == 0.0) return Eigen::Vector3d::Zero();
  const Eigen::Vector3d u = magnet.moment / m;
  const Eigen::Vector3d e1 = u.unitOrthogonal();
  const Eigen::Vector3d e2 = u.cross(e1);
  const double a = 0.5 * diameter;
  const double magnetisation = m / (std::numbers::pi * a * a * thickness);  // A/m

  std::vector<double> gx, gw;
  gauss_legendre(radial_nodes, gx, gw);
  const double dphi = 2.0 * std::numbers::pi / angular_nodes;
  std::vector<Eigen::Vector3d> ring(static_cast<std::size_t>(angular_nodes));
  for (int j = 0; j < angular_nodes; ++j) {
    const double phi = dphi * (j + 0.5);
    ring[static_cast<std::size_t>(j)] = std::cos(phi) * e1 + std::sin(phi) * e2;
  }

  Eigen::Vector3d total = Eigen::Vector3d::Zero();
  for (int face = 0; face < 2; ++face) {
    const double sign = face == 0 ? 1.0 : -1.0;
    const Eigen::Vector3d rel = point - (magnet.position + sign * 0.5 * thickness * u);  // point - face centre
    Eigen::Vector3d acc = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < gx.size(); ++i) {
      const double rho = 0.5 * a * (gx[i] + 1.0);
      const double weight = 0.5 * a * gw[i] * rho * dphi;
      Eigen::Vector3d ring_sum = Eigen::Vector3d::Zero();
      for (const Eigen::Vector3d& dir : ring) {
        const Eigen::Vector3d d = rel - rho * dir;
        const double r2 = d.squaredNorm();
        ring_sum += d / (r2 * std::sqrt(r2));
      }
      acc += weight * ring_sum;
    }
    total += sign * acc;
  }
  return kMu0Over4Pi * magnetisation * total;
}

}  // namespace magtrack::sim
