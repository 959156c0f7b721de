#include "plan_svg.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <vector>

#include "svg_plot.hpp"

namespace magtrack::cli {

namespace {

namespace svg = tools::svg;

constexpr int kPerRow = 3;
constexpr double kSlice = 250.0;                  // px, one slice's plot box
constexpr double kCellW = kSlice + 100.0, kCellH = kSlice + 80.0;
constexpr double kTop = 92.0, kLeft = 70.0, kBarWidth = 110.0;
constexpr const char* kTooCloseFill = "#ffffff";
constexpr const char* kUnobservableFill = "#cf222e";

// The worst-case sigma of every evaluated point with a bound, mm.
std::vector<double> finite_sigmas_mm(const PrecisionMap& map) {
  std::vector<double> v;
  for (const PrecisionPoint& p : map.points)
    if (p.status != PointStatus::kTooClose && std::isfinite(p.worst.position)) v.push_back(p.worst.position * 1e3);
  return v;
}

// The colour scale: log from the smallest to the largest sigma (a decade when they are equal).
svg::ColourScale sigma_scale(const PrecisionMap& map) {
  const std::optional<svg::Range> r = svg::finite_range(finite_sigmas_mm(map));
  svg::Range range = r.value_or(svg::Range{0.01, 1.0});
  if (!(range.lo > 0.0)) range.lo = std::max(range.hi * 1e-4, 1e-6);
  if (!(range.hi > range.lo * 1.0001)) range = {range.lo / 3.0, range.lo * 3.0};
  return {range, true};
}

double level_step(const std::vector<double>& levels, double fallback) {
  return levels.size() > 1 ? levels[1] - levels[0] : fallback;
}

// The x and y extent of the grid and the sensors, mm, widened to equal scales on a square box.
std::pair<svg::Range, svg::Range> slice_ranges(const SensorArray& array, const PrecisionMap& map, double dx, double dy) {
  svg::Range x{map.xs.front() * 1e3 - dx / 2, map.xs.back() * 1e3 + dx / 2};
  svg::Range y{map.ys.front() * 1e3 - dy / 2, map.ys.back() * 1e3 + dy / 2};
  for (const SensorPlacement& s : array.sensors) {
    x = {std::min(x.lo, s.position.x() * 1e3 - 2), std::max(x.hi, s.position.x() * 1e3 + 2)};
    y = {std::min(y.lo, s.position.y() * 1e3 - 2), std::max(y.hi, s.position.y() * 1e3 + 2)};
  }
  const double half = std::max(x.span(), y.span()) / 2, cx = (x.lo + x.hi) / 2, cy = (y.lo + y.hi) / 2;
  return {{cx - half, cx + half}, {cy - half, cy + half}};
}

std::string sensor_marks(const svg::Axes& axes, const SensorArray& array) {
  std::string out;
  for (const SensorPlacement& s : array.sensors) {
    const double x = axes.px(s.position.x() * 1e3), y = axes.py(s.position.y() * 1e3);
    out += fmt::format("<rect class=\"sensor\" data-id=\"{}\" x=\"{:.1f}\" y=\"{:.1f}\" width=\"7\" height=\"7\" "
                       "fill=\"white\" stroke=\"black\" stroke-width=\"1.2\"/>\n",
                       s.id, x - 3.5, y - 3.5);
  }
  return out;
}

// One z level: its cells, the rule-of-thumb failures ringed, the sensors on top.
std::string slice_panel(const SensorArray& array, const PrecisionMap& map, const svg::ColourScale& scale, std::size_t iz) {
  const double dx = level_step(map.xs, map.options.x.step) * 1e3, dy = level_step(map.ys, map.options.y.step) * 1e3;
  const auto [xr, yr] = slice_ranges(array, map, dx, dy);
  const double col = static_cast<double>(iz % kPerRow), row = static_cast<double>(iz / kPerRow);
  const svg::Axes axes{{kLeft + col * kCellW, kTop + row * kCellH, kSlice, kSlice}, xr, yr, false};
  std::string out = svg::begin_axes(axes, {fmt::format("z = {:.1f} mm", map.zs[iz] * 1e3), "x (mm)", "y (mm)", {}, {}},
                                    fmt::format("clip-z{}", iz));
  for (std::size_t iy = 0; iy < map.ys.size(); ++iy) {
    for (std::size_t ix = 0; ix < map.xs.size(); ++ix) {
      const PrecisionPoint& p = map.at(ix, iy, iz);
      const double x = map.xs[ix] * 1e3, y = map.ys[iy] * 1e3;
      const bool close = p.status == PointStatus::kTooClose;
      const std::string fill = close ? kTooCloseFill
                                     : (std::isfinite(p.worst.position) ? scale.colour(p.worst.position * 1e3) : kUnobservableFill);
      out += svg::heat_cell(axes, x, y, dx, dy, fill);
      if (!close && p.rule_worst.verdict != RuleVerdict::kOk)
        out += fmt::format("<circle class=\"rule-fail\" cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"1.6\" fill=\"white\"/>\n",
                           axes.px(x), axes.py(y));
    }
  }
  out += sensor_marks(axes, array);
  return out + svg::end_axes();
}

std::string header(const SensorArray& array, const PrecisionMap& map) {
  const PrecisionMapOptions& o = map.options;
  const Eigen::Vector3d b = o.background * 1e6;
  std::string out = svg::text(20, 26, fmt::format("magtrack plan: array '{}' ({} sensors)", array.name, array.size()),
                              "font-size=\"16\" font-weight=\"bold\"");
  out += svg::text(20, 46,
                   fmt::format("Worst-case Cramer-Rao 1-sigma position error over {} moment directions, mm (colour, log "
                               "scale); |m| {:.4g} A m^2, noise {:g} uT per axis, B0 ({:g}, {:g}, {:g}) uT, {} parameters",
                               o.moment_directions.size(), o.moment_magnitude, o.noise_sigma * 1e6, b.x(), b.y(), b.z(),
                               o.num_parameters()),
                   "class=\"summary\"");
  out += svg::text(20, 64,
                   "Squares: sensors. White dot: the rule of thumb fails (field too weak or too strong on too many "
                   "sensors). White cell: within 1.5 mm of a sensor (not evaluated); red: unobservable.",
                   "class=\"summary\" fill=\"#555\"");
  return out;
}

}  // namespace

std::string plan_svg(const SensorArray& array, const PrecisionMap& map) {
  const std::size_t slices = map.zs.size();
  const std::size_t rows = (slices + kPerRow - 1) / kPerRow;
  const std::size_t columns = std::min<std::size_t>(slices, kPerRow);
  const double width = kLeft + static_cast<double>(columns) * kCellW + kBarWidth;
  const double height = kTop + static_cast<double>(rows) * kCellH;
  const svg::ColourScale scale = sigma_scale(map);
  std::string out = svg::document_begin(std::max(width, 760.0), height);
  out += header(array, map);
  for (std::size_t iz = 0; iz < slices; ++iz) out += slice_panel(array, map, scale, iz);
  out += svg::colour_bar({kLeft + static_cast<double>(columns) * kCellW - 40, kTop + 10, 18, kSlice - 10}, scale,
                         "sigma (mm)");
  return out + svg::document_end();
}

}  // namespace magtrack::cli
