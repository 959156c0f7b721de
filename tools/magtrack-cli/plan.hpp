// `plan`: the Cramer-Rao precision map of an array (libmagtrack precision.hpp) as a table, CSV, JSONL or an SVG
// picture (plan_svg.hpp).
#pragma once

#include <string>

#include "magtrack/precision.hpp"
#include "magtrack/sim.hpp"

namespace magtrack::cli {

enum class PlanFormat { kTable, kCsv, kJsonl, kSvg };

struct PlanConfig {
  std::string array_file;           // empty: the paper 3+5 array
  std::string x_mm = "-25:25:5";    // A:B:STEP or one value, mm
  std::string y_mm = "-25:25:5";
  std::string z_mm = "18:45:3";
  double moment_am2 = sim::default_magnet_moment();
  double noise_ut = sim::kDefaultNoiseSigma * 1e6;
  std::string b0_ut = "0,20,-42";   // X,Y,Z uT
  int params = 9;                   // 9 | 8 | 7
  PlanFormat format = PlanFormat::kTable;
  std::string output = "-";
  bool force = false;
};

// Parses "A:B:STEP" (or "A") in mm into a GridAxis in metres; throws UsageError naming `option`.
GridAxis parse_range_mm(const std::string& option, const std::string& text);

// Runs `plan`; returns the exit code. Throws UsageError / RuntimeFailure (track.hpp).
int run_plan(const PlanConfig& config);

}  // namespace magtrack::cli
