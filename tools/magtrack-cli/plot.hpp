// `plot`: pictures of a run from the rows `track` wrote (pose_table.hpp): position against time, the xy
// trail, chi2/dof and status over time, |m| and B0, and, with truth columns, the position error against
// the Cramer-Rao bound. An SVG document, or an HTML page with the SVG inline (no external reference).
#pragma once

#include <string>

#include "pose_table.hpp"

namespace magtrack::cli {

enum class PlotFormat { kAuto, kSvg, kHtml };

struct PlotConfig {
  std::string input;                    // a CSV or JSONL file of `track`
  std::string output = "-";             // "-": stdout
  PlotFormat format = PlotFormat::kAuto;  // auto: by the output's extension (.html/.htm: HTML), else SVG
  bool force = false;                   // replace an existing output file
  std::string title;                    // default: "magtrack run: FILE"
};

// The SVG document of a run. Throws UsageError naming `source_name` when the time or position
// columns are missing.
std::string run_plot_svg(const PoseTable& table, const std::string& source_name, const std::string& title);

// A self-contained HTML page showing `svg` under `title`.
std::string html_page(const std::string& title, const std::string& svg);

// Runs `plot`; returns the exit code. Throws UsageError / RuntimeFailure (track.hpp).
int run_plot(const PlotConfig& config);

}  // namespace magtrack::cli
