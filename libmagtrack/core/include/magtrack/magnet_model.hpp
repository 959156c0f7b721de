// Magnet models of known shape for the fit and the synthetic sensor model: the point dipole (the
// paper's Eq. 5), the uniformly magnetised sphere and the axially magnetised cylinder.
//
// Sphere: outside it, its field is exactly that of a point dipole at its centre (a uniformly
// magnetised sphere's external field is purely dipolar), so it fits as fast as the dipole; its size
// only marks the region a sensor cannot be in.
//
// Cylinder (radius a, half height b, axis u = m / |m|, magnetisation M = |m| / V along u, V = 2 pi a^2 b):
// closed form of Derby and Olbert, "Cylindrical magnets and ideal solenoids", Am. J. Phys. 78 (2010)
// 229, with Bulirsch's generalised complete elliptic integral
//   cel(kc, p, c, s) = int_0^{pi/2} (c cos^2 t + s sin^2 t) / ((cos^2 t + p sin^2 t) sqrt(cos^2 t + kc^2 sin^2 t)) dt
// (R. Bulirsch, Numer. Math. 13 (1969) 305, evaluated by his AGM-like iteration). In the magnet's frame
// (rho from the axis, z along u, z+- = z +- b, B_0 = mu0 M / pi):
//   B_rho = B_0 [alpha+ cel(k+, 1, 1, -1) - alpha- cel(k-, 1, 1, -1)]
//   B_z   = B_0 a / (a + rho) [beta+ cel(k+, g^2, 1, g) - beta- cel(k-, g^2, 1, g)]
//   alpha = a / sqrt(z^2 + (rho + a)^2), beta = z alpha / a, g = (a - rho) / (a + rho),
//   k = sqrt((z^2 + (a - rho)^2) / (z^2 + (a + rho)^2)).
// The gradient has a closed form too: the cylinder is a solenoid sheet of current M per unit length, so
// dB/dz along the axis is the difference of the two end loops' fields (Jackson's loop in K and E,
// written with cel so that nothing cancels near the axis); dB_z/drho = dB_rho/dz (curl B = 0) and
// dB_rho/drho = -B_rho/rho - dB_z/dz (div B = 0), with B_rho/rho from a series in k^2 near the axis.
// The moment derivative follows from the field and its gradient: a rotation w of the magnet changes
// the field by (G [d]x - [B]x) w, and |m| scales it. Valid outside the magnet (the fit rejects a pose
// that puts a sensor inside it).
//
// Units: any consistent set; `c` is the dipole constant mu0 / (4 pi) in them (kMu0Over4Pi = 1e-7 in SI,
// kScaledFieldConstant = 1e5 for mm, mA m^2 and uT).
#pragma once

#include "magtrack/export.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <string>
#include <string_view>

#include "magtrack/dipole_model.hpp"

namespace magtrack {

struct MAGTRACK_EXPORT MagnetModel {
  enum class Shape : std::uint8_t { kPointDipole, kSphere, kCylinder };
  Shape shape = Shape::kPointDipole;
  double diameter = 0.0;  // m (sphere, cylinder)
  double height = 0.0;    // m (cylinder: its length along the magnetisation)

  static MagnetModel point_dipole() { return {}; }
  static MagnetModel sphere(double diameter = 0.0) { return {Shape::kSphere, diameter, 0.0}; }
  static MagnetModel cylinder(double diameter, double height) { return {Shape::kCylinder, diameter, height}; }

  // The field differs from the point dipole's (only the cylinder's does).
  bool finite() const { return shape == Shape::kCylinder; }
  // True when `point` (m, relative to the magnet's centre, axis `axis`, unit) is inside the magnet.
  bool contains(const Eigen::Vector3d& point, const Eigen::Vector3d& axis) const;
  bool IsValid(std::string* error = nullptr) const;
  // "dipole", "sphere", "sphere:D_mm", "cylinder:D_mm,H_mm" (the parse_magnet_model syntax).
  std::string describe() const;
};

// "dipole", "sphere", "sphere:D_mm" or "cylinder:D_mm,H_mm" (diameter and height in millimetres).
// False with *error saying what is wrong.
MAGTRACK_EXPORT bool parse_magnet_model(std::string_view text, MagnetModel* out, std::string* error);

// Bulirsch's cel(kc, p, c, s) for kc != 0 and p >= 0 (see the header comment). NaN for kc == 0.
MAGTRACK_EXPORT double bulirsch_cel(double kc, double p, double c, double s);

// The cylinder's field at d = point - centre and its derivatives dB/dd (the field gradient; dB with
// respect to the magnet's position is -dB_dd) and dB/dm, in the units of `c` (see the header comment).
// dB_dd and dB_dm may be null.
MAGTRACK_EXPORT void cylinder_field_jacobian(const Eigen::Vector3d& d, const Eigen::Vector3d& m, double radius,
                                             double half_height, double c, Eigen::Vector3d* field,
                                             Eigen::Matrix3d* dB_dd, Eigen::Matrix3d* dB_dm);

// Field (T, SI) of one magnet of the model at `point` (the dipole's position is the magnet's centre,
// its moment the magnet's total moment).
MAGTRACK_EXPORT Eigen::Vector3d magnet_field(const Eigen::Vector3d& point, const Dipole& magnet, const MagnetModel& model);

}  // namespace magtrack
