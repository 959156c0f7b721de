// The small enums that several headers share: the fit's robust losses (fits and calibration), how a fit
// ended (fits, tracker) and a frame's tracking status (tracker, Session, pose rows).
#pragma once

#include <cstdint>

#include "magtrack/export.hpp"

namespace magtrack {

// A fit's loss on each sensor's residual: least squares, or a robust loss against outliers (the scale
// is in the options that use it).
enum class RobustLoss : std::uint8_t { kNone, kHuber, kCauchy };

// Why a fit stopped.
enum class FitTermination : std::uint8_t {
  kConverged,          // a tolerance was met
  kHitIterationLimit,  // max_iterations reached first
  kDiverged,           // left the valid region (too close to a sensor, too far, non-finite)
  kNonFiniteInput,     // a valid sensor's field or the initial guess is NaN or infinite
  kInvalidInput,       // fewer valid field components than parameters, or a bad initial guess
};
MAGTRACK_EXPORT const char* to_string(FitTermination t);

// One frame's outcome in the tracker.
enum class TrackStatus : std::uint8_t {
  kTracking,      // warm fit accepted
  kReacquired,    // cold start succeeded (first frame, or after a loss)
  kLost,          // no acceptable fit, warm or cold
  kMagnetAbsent,  // the background alone explains the frame, or |m| < min_moment
  kInvalidFrame,  // wrong size, a non-finite valid sensor, too few valid sensors
};
MAGTRACK_EXPORT const char* to_string(TrackStatus s);

}  // namespace magtrack
