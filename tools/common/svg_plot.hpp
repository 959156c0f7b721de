// svg_plot: the small SVG drawing kit the tools share (magtrack-cli plot and plan --format svg, the
// magtrack-calibrate report): XML escaping, 1-2-5 axis ticks, axes with tick labels and units, traces,
// legends, heat-map cells and a colour bar. Strings in, strings out: no state, no file I/O.
//
// Every element a test may look for carries a class: "axes" (one group per plot), "tick" (a tick label,
// with data-value), "trace" (one per series, with data-label), "legend", "cell", "colour-bar".
#pragma once

#include <functional>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace magtrack::tools::svg {

// `text` fit for XML character data and attribute values (&, <, >, " and ' escaped; control
// characters other than tab and newline, which XML 1.0 forbids, become '?').
std::string escape(std::string_view text);

// A closed interval of data values.
struct Range {
  double lo = 0.0;
  double hi = 1.0;
  double span() const { return hi - lo; }
};

// The range of the finite values; nothing when there is none.
std::optional<Range> finite_range(std::span<const double> values);
// Both ranges together (either may be missing).
std::optional<Range> merged(std::optional<Range> a, std::optional<Range> b);

// The 1-2-5 step (1, 2 or 5 times a power of ten) that cuts `span` into about `target` intervals.
double nice_step(double span, int target);
// `r` widened to multiples of its nice step; a range of zero width becomes one around its value.
Range nice_range(Range r, int target = 5);
// The multiples of nice_step inside `r` (ends included within rounding).
std::vector<double> nice_ticks(Range r, int target = 5);
// Ticks of a logarithmic axis over a positive range: 1, 2 and 5 times the powers of ten inside it
// (only the powers of ten when that gives at least three).
std::vector<double> log_ticks(Range r);
// A tick value with as many decimals as `step` needs ("0.25", "-10", "1e-05" for tiny steps).
std::string tick_label(double value, double step);

// A rectangle on the page, px.
struct Box {
  double x = 0.0, y = 0.0, w = 0.0, h = 0.0;
};

// A plot area and the data ranges it shows; y may be logarithmic (a positive range then).
struct Axes {
  Box box;
  Range x, y;
  bool log_y = false;
  double px(double data_x) const;
  double py(double data_y) const;
};

struct AxisLabels {
  std::string title;  // above the plot
  std::string x;      // under the x axis, with its unit: "time (s)"
  std::string y;      // beside the y axis, with its unit
  // When given: these labels at these y values replace the numeric y ticks (a category axis).
  std::vector<std::pair<double, std::string>> y_categories;
  std::vector<std::pair<double, std::string>> x_categories;  // the same for the x axis
};

// The opening <svg> element (white background, a default font) and the closing one.
std::string document_begin(double width, double height);
std::string document_end();
// One <text> element; `attributes` are written as given (escape any data in them).
std::string text(double x, double y, std::string_view content, std::string_view attributes = {});

// The plot frame, grid lines, tick marks and labels on both axes, the title and the axis labels; opens
// <g class="axes" data-title=...> and a clip group for the data: close them with end_axes().
// `clip_id` must be unique in the document; `tick_target`: about how many numeric ticks per axis.
std::string begin_axes(const Axes& axes, const AxisLabels& labels, std::string_view clip_id, int tick_target = 5);
std::string end_axes();

struct TraceStyle {
  std::string label;   // the legend's name of the series
  std::string colour;  // any SVG colour
  double width = 1.3;
  std::string dash;    // SVG dasharray, empty for a solid line
};

// The points (xs[i], ys[i]) joined in order as one <path class="trace">; a non-finite value breaks
// the line. At most `max_points` points are drawn (an even stride through the data).
std::string trace(const Axes& axes, std::span<const double> xs, std::span<const double> ys,
                  const TraceStyle& style, std::size_t max_points = 4000);

struct LegendEntry {
  std::string label;
  std::string colour;
  std::string dash;
};
// The entries in rows from (x, y) (y: the first row's text baseline), each a line sample and its label;
// a new row starts where the next entry would pass x + max_width (0: one row).
std::string legend(double x, double y, std::span<const LegendEntry> entries, double max_width = 0.0);

// Maps values to colours: a perceptual blue-green-yellow ramp (viridis-like) over `range`, linear or
// logarithmic (range positive). Values outside are clamped.
struct ColourScale {
  Range range;
  bool log = false;
  std::string colour(double value) const;
  double fraction(double value) const;  // 0 at range.lo, 1 at range.hi
};
// Colour of a fraction 0..1 of the ramp, "#rrggbb".
std::string ramp_colour(double fraction);

// One heat-map cell centred on (x, y) data, `dx` by `dy` data wide, filled with `fill`.
std::string heat_cell(const Axes& axes, double x, double y, double dx, double dy, std::string_view fill);

// A vertical colour bar in `box` with the scale's ticks (linear: nice ticks; log: log_ticks) and
// `unit` beside it: <g class="colour-bar">.
std::string colour_bar(const Box& box, const ColourScale& scale, std::string_view unit);

}  // namespace magtrack::tools::svg
