// Internal: the precision of a calibration (calibration_precision.cpp) - standard errors of every
// parameter from the normal equations of the two stages, scaled by the measured residual, and the
// coverage of field directions with the advice it leads to.
//
// Stage 1 of sensor k has the 9 parameters p = (O in counts, the lower triangle of T in uT per count:
// t00 t10 t11 t20 t21 t22). With r_n = B0 - |T (V_n - O)| (the algebraic residual has the same Jacobian
// on the sphere), Cov(p) = s^2 (J^T J)^-1 with s^2 = sum r_n^2 / (N - 9). The derived figures (offset
// T O in uT, gains, non-orthogonality) get D Cov(p) D^T, D their Jacobian in p (central differences).
// Stage 2: the rotation error delta (R = R^ exp([delta]x), sensor k axes) has the noise covariance
// s2^2 (sum |b_k|^2 I - b_k b_k^T)^-1 (s2^2 = sum |b0 - R b_k|^2 / (3M - 3)) plus G Cov(p0, pk) G^T, G
// the derivative of the least-squares rotation (Kabsch) with respect to both sensors' Stage-1 parameters.
// Limits: first order (small errors), white noise, the two stages' errors taken as independent (Stage 1
// sees the radial part of the noise, Stage 2 the tangential part); with a robust loss the figures are
// those of the reweighted fit (robust_weight).
#pragma once

#include <Eigen/Core>

#include <string>
#include <vector>

#include "magtrack/types.hpp"  // RobustLoss

namespace magtrack::calibration_detail {

// The weight rho'(r^2) of a reading under a robust loss of scale a (1 without one): the normal equations
// of the robust fit are J^T W J, its residual variance sum w r^2 / (sum w - p), so rejected outliers
// neither inflate nor deflate the figures.
double robust_weight(double r2, RobustLoss loss, double a);

using Matrix9d = Eigen::Matrix<double, 9, 9>;
using Vector9d = Eigen::Matrix<double, 9, 1>;

// The gradient of -|b| = -|T d| (d = V - O) in p = (O, t00 t10 t11 t20 t21 t22), the Stage-1 Jacobian row of
// one reading; nb = |b| > 0. Shared by the covariance and the conditioning check so both see one model.
inline Vector9d ellipsoid_jacobian_row(const Eigen::Vector3d& d, const Eigen::Vector3d& b, double nb,
                                       const Eigen::Matrix3d& t) {
  Vector9d j;
  j.head<3>() = t.transpose() * b / nb;
  j(3) = -b(0) * d(0) / nb;
  j(4) = -b(1) * d(0) / nb;
  j(5) = -b(1) * d(1) / nb;
  j(6) = -b(2) * d(0) / nb;
  j(7) = -b(2) * d(1) / nb;
  j(8) = -b(2) * d(2) / nb;
  return j;
}

// Cov(p) of one sensor's Stage 1 at (o, t); false when J^T J is singular (then cov is left untouched).
bool ellipsoid_covariance(const Eigen::Matrix3Xd& v, const Eigen::Vector3d& o, const Eigen::Matrix3d& t, double b0,
                          RobustLoss loss, double loss_scale, Matrix9d& cov);

struct DerivedSigmas {
  Eigen::Vector3d offset_ut, gain, non_orthogonality_deg;
};
// The 1-sigma figures of the derived parameters at (o, t) from Cov(p); lsb_per_ut the nominal sensitivity.
DerivedSigmas derived_sigmas(const Eigen::Vector3d& o, const Eigen::Matrix3d& t, double lsb_per_ut, const Matrix9d& cov);

// The 1-sigma components (deg, sensor k axes) of the rotation error of r, fitted to the shared readings
// v0, vk (counts) of sensors 0 and k at their Stage-1 solutions and covariances.
Eigen::Vector3d rotation_sigmas_deg(const Eigen::Matrix3Xd& v0, const Eigen::Matrix3Xd& vk, const Eigen::Vector3d& o0,
                                    const Eigen::Matrix3d& t0, const Matrix9d& cov0, const Eigen::Vector3d& ok,
                                    const Eigen::Matrix3d& tk, const Matrix9d& covk, const Eigen::Matrix3d& r,
                                    RobustLoss loss, double loss_scale);

// Plain-words advice for each of the six directions (+-x, +-y, +-z of the output frame) the unit field
// directions u (3 x N) hardly visit: fewer than a quarter of the readings an even tumble would put
// within 45 deg of it. frame: "the board's" or "sensor 0's".
std::vector<std::string> missing_attitudes(const Eigen::Matrix3Xd& u, const std::string& frame);

}  // namespace magtrack::calibration_detail
