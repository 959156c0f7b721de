// Internal: the Ceres refinements of the calibration (calibration_solve.cpp, the one translation unit
// that includes Ceres), called by calibration.cpp after its closed-form starts.
#pragma once

#include <Eigen/Core>

#include "magtrack/calibration.hpp"

namespace magtrack::calibration_detail {

struct RefineResult {
  int iterations = 0;
  bool converged = false;
};

// Stage 1 (Eq. 1): offset and lower-triangular T of one sensor from its raw readings v (counts).
RefineResult refine_ellipsoid(const Eigen::Matrix3Xd& v, double b0, CalibrationResidual residual, RobustLoss loss,
                              double loss_scale, int max_iterations, Eigen::Vector3d& offset, Eigen::Matrix3d& t);
// Stage 2 (Eq. 3): rotation r taking sensor k's corrected fields onto the reference sensor's.
RefineResult refine_rotation(const Eigen::Matrix3Xd& b_ref, const Eigen::Matrix3Xd& b_k, RobustLoss loss,
                             double loss_scale, int max_iterations, Eigen::Matrix3d& r);

}  // namespace magtrack::calibration_detail
