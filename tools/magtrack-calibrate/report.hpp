// magtrack-calibrate --report: a self-contained SVG picture of a calibration (docs/calibrate.md).
#pragma once

#include <string>

#include "magtrack/calibration.hpp"

namespace magtrack::calibrate_tool {

// One SVG document: per sensor, the raw readings (nominal sensitivity, uT) and the corrected ones
// (T (V - O), uT) of the readings near the sensor's xy plane, projected on it (an offset ellipse becomes
// a centred circle of radius B0; a rejected sensor: all its raw readings, around their median magnitude);
// the histogram of the Stage-1 residuals B0 - |b| of all fitted sensors, counts on its y axis; sqrt(E_k)
// per sensor against the consistency alert threshold; per sensor, the map of the field directions it saw
// (coverage_map, output frame); the reasons, the advice and every sensor's 1-sigma figures (and drift
// coefficients) in words. Axes carry 1-2-5 ticks and units (tools/common/svg_plot).
std::string svg_report(const CalibrationSet& set, const Calibration& cal, const CalibrationOptions& options,
                       const std::string& title);

}  // namespace magtrack::calibrate_tool
