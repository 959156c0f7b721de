// `plan --format svg`: the precision map (magtrack/precision.hpp) as one heat map per z level, the
// sensors drawn on each, a shared logarithmic colour scale of the worst-case Cramer-Rao sigma in mm.
#pragma once

#include <string>

#include "magtrack/geometry.hpp"
#include "magtrack/precision.hpp"

namespace magtrack::cli {

std::string plan_svg(const SensorArray& array, const PrecisionMap& map);

}  // namespace magtrack::cli
