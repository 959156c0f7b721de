#include "plot.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>

#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "output.hpp"
#include "svg_plot.hpp"
#include "track.hpp"

namespace magtrack::cli {

namespace {

namespace svg = tools::svg;
using Values = std::vector<double>;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kPageWidth = 1040.0;
constexpr double kCellWidth = kPageWidth / 2;
constexpr double kCellHeight = 300.0;
constexpr double kHeaderHeight = 78.0;
constexpr double kPlotWidth = 410.0, kPlotHeight = 200.0;

const std::array<const char*, 3> kAxisColours{"#d62728", "#2ca02c", "#1f77b4"};  // x, y, z
const std::array<const char*, 4> kMagnetColours{"#1f77b4", "#d62728", "#2ca02c", "#9467bd"};
const std::array<const char*, 3> kAxisDashes{"", "6,3", "2,2"};
const std::array<const char*, 3> kAxisNames{"x", "y", "z"};

// One magnet's columns (nullptr where the file has none).
struct MagnetColumns {
  std::string label;  // "" for the one-magnet file, else "m1" ...
  std::array<const Values*, 3> position{}, sigma{}, truth{};
  const Values* m_abs = nullptr;
  const Values* err = nullptr;
  const Values* crb = nullptr;
};

// What the pictures show, taken from the table.
struct Run {
  const Values* time = nullptr;
  std::vector<MagnetColumns> magnets;
  const Values* chi2 = nullptr;
  std::array<const Values*, 3> b0{};
  const std::vector<std::string>* status = nullptr;
  bool truth = false;
};

MagnetColumns magnet_columns(const PoseTable& t, const std::string& prefix, const std::string& label) {
  MagnetColumns m;
  m.label = label;
  for (std::size_t a = 0; a < 3; ++a) {
    m.position[a] = t.numbers(prefix + kAxisNames[a] + "_mm");
    m.sigma[a] = t.numbers(prefix + "s" + kAxisNames[a] + "_mm");
    m.truth[a] = t.numbers(prefix + "true_" + kAxisNames[a] + "_mm");
  }
  m.m_abs = t.numbers(prefix + "m_abs");
  m.err = t.numbers(prefix + "err_mm");
  m.crb = t.numbers(prefix + "crb_mm");
  return m;
}

bool has_position(const MagnetColumns& m) { return m.position[0] && m.position[1] && m.position[2]; }

// The one-magnet columns, or m1_ .. m<N>_ of a --magnets N file.
std::vector<MagnetColumns> find_magnets(const PoseTable& t, const std::string& name) {
  std::vector<MagnetColumns> magnets;
  if (MagnetColumns one = magnet_columns(t, "", ""); has_position(one)) return {one};
  for (int i = 1;; ++i) {
    MagnetColumns m = magnet_columns(t, fmt::format("m{}_", i), fmt::format("m{}", i));
    if (!has_position(m)) break;
    magnets.push_back(m);
  }
  if (magnets.empty())
    throw UsageError(fmt::format("{}: no position columns: expected x_mm, y_mm, z_mm (or m1_x_mm, m1_y_mm, m1_z_mm "
                                 "... of track --magnets N; docs/cli.md, Output columns)",
                                 name));
  return magnets;
}

Run find_run(const PoseTable& t, const std::string& name) {
  Run r;
  r.time = t.numbers("time_s");
  if (r.time == nullptr)
    throw UsageError(fmt::format("{}: no numeric column 'time_s' (the rows of magtrack-cli track; docs/cli.md, "
                                 "Output columns)",
                                 name));
  r.magnets = find_magnets(t, name);
  r.chi2 = t.numbers("chi2_dof");
  for (std::size_t a = 0; a < 3; ++a) r.b0[a] = t.numbers(fmt::format("b0{}_uT", kAxisNames[a]));
  if (const PoseTable::Column* s = t.find("status"); s != nullptr && s->words) r.status = &s->texts;
  for (const MagnetColumns& m : r.magnets) r.truth = r.truth || m.err != nullptr;
  return r;
}

// ---- numbers ----

Values norm3(const std::array<const Values*, 3>& v, double scale = 1.0) {
  if (!v[0] || !v[1] || !v[2]) return {};
  Values out(v[0]->size());
  for (std::size_t i = 0; i < out.size(); ++i)
    out[i] = scale * std::sqrt((*v[0])[i] * (*v[0])[i] + (*v[1])[i] * (*v[1])[i] + (*v[2])[i] * (*v[2])[i]);
  return out;
}

Values scaled(const Values& v, double k) {
  Values out(v);
  for (double& x : out) x *= k;
  return out;
}

double rms(const Values& v) {
  double sum = 0.0;
  std::size_t n = 0;
  for (const double x : v)
    if (std::isfinite(x)) {
      sum += x * x;
      ++n;
    }
  return n ? std::sqrt(sum / static_cast<double>(n)) : kNaN;
}

// The q-quantile of the finite values (NaN when none).
double quantile(const Values& v, double q) {
  Values f;
  for (const double x : v)
    if (std::isfinite(x)) f.push_back(x);
  if (f.empty()) return kNaN;
  const auto k = static_cast<std::ptrdiff_t>(q * static_cast<double>(f.size() - 1));
  std::nth_element(f.begin(), f.begin() + k, f.end());
  return f[static_cast<std::size_t>(k)];
}

svg::Range time_range(const Run& r) {
  const std::optional<svg::Range> t = svg::finite_range(*r.time);
  if (!t) return {0.0, 1.0};
  return t->span() > 0.0 ? *t : svg::nice_range(*t);
}

// ---- panels ----

// The plot box of grid cell (column, row).
svg::Box cell_box(int column, int row) {
  return {column * kCellWidth + 70.0, kHeaderHeight + row * kCellHeight + 30.0, kPlotWidth, kPlotHeight};
}

struct Series {
  const Values* x;
  Values y;
  svg::TraceStyle style;
};

// A time-series panel: the series against the time, a legend of their labels under the plot.
std::string series_panel(const svg::Box& box, const Run& r, const svg::AxisLabels& labels, const std::vector<Series>& series,
                         std::optional<svg::Range> y_range, const std::string& clip_id, bool log_y = false) {
  if (!y_range) {
    for (const Series& s : series) y_range = svg::merged(y_range, svg::finite_range(s.y));
    if (!y_range) y_range = svg::Range{0.0, 1.0};
    if (!log_y) y_range = svg::nice_range(*y_range);
  }
  const svg::Axes axes{box, time_range(r), *y_range, log_y};
  std::string out = svg::begin_axes(axes, labels, clip_id);
  std::vector<svg::LegendEntry> legend;
  for (const Series& s : series) {
    out += svg::trace(axes, *s.x, s.y, s.style);
    legend.push_back({s.style.label, s.style.colour, s.style.dash});
  }
  out += svg::end_axes();
  return out + svg::legend(box.x, box.y + box.h + 48, legend, kCellWidth - 40);
}

// The trace style of axis a of magnet i: colour by axis with one magnet, by magnet (dash by axis) with several.
svg::TraceStyle axis_style(const Run& r, std::size_t i, std::size_t a) {
  const bool several = r.magnets.size() > 1;
  const std::string name = several ? r.magnets[i].label + " " + kAxisNames[a] : kAxisNames[a];
  return {name, several ? kMagnetColours[i % kMagnetColours.size()] : kAxisColours[a], 1.3, several ? kAxisDashes[a] : ""};
}

// The style of magnet i's series `what` ("fit", "|m|"): "m<i> " in front when there are several.
svg::TraceStyle magnet_style(const Run& r, std::size_t i, const std::string& what) {
  const std::string label = r.magnets.size() > 1 ? r.magnets[i].label + " " + what : what;
  return {label, kMagnetColours[i % kMagnetColours.size()], 1.3, ""};
}

std::string position_panel(const Run& r) {
  std::vector<Series> series;
  for (std::size_t i = 0; i < r.magnets.size(); ++i)
    for (std::size_t a = 0; a < 3; ++a) series.push_back({r.time, *r.magnets[i].position[a], axis_style(r, i, a)});
  return series_panel(cell_box(0, 0), r, {"Position", "time (s)", "position (mm)", {}, {}}, series, std::nullopt, "clip-position");
}

// Equal scales on both axes: the smaller span widened about its centre to the other's px per mm.
std::pair<svg::Range, svg::Range> equal_aspect(svg::Range x, svg::Range y, const svg::Box& box) {
  const double per_px = std::max(x.span() / box.w, y.span() / box.h);
  const double cx = (x.lo + x.hi) / 2, cy = (y.lo + y.hi) / 2;
  return {{cx - per_px * box.w / 2, cx + per_px * box.w / 2}, {cy - per_px * box.h / 2, cy + per_px * box.h / 2}};
}

std::string trail_panel(const Run& r) {
  const svg::Box box = cell_box(1, 0);
  std::optional<svg::Range> xr, yr;
  for (const MagnetColumns& m : r.magnets) {
    xr = svg::merged(xr, svg::finite_range(*m.position[0]));
    yr = svg::merged(yr, svg::finite_range(*m.position[1]));
  }
  const svg::Range xn = svg::nice_range(xr.value_or(svg::Range{-1, 1})), yn = svg::nice_range(yr.value_or(svg::Range{-1, 1}));
  const auto [x_range, y_range] = equal_aspect(xn, yn, box);
  const svg::Axes axes{box, x_range, y_range, false};
  std::string out = svg::begin_axes(axes, {"Trail, top view (xy)", "x (mm)", "y (mm)", {}, {}}, "clip-trail");
  std::vector<svg::LegendEntry> legend;
  for (std::size_t i = 0; i < r.magnets.size(); ++i) {
    const MagnetColumns& m = r.magnets[i];
    const svg::TraceStyle named = magnet_style(r, i, "fit");  // "fit", or "m<i> fit"
    if (m.truth[0] && m.truth[1]) {
      const svg::TraceStyle truth{r.magnets.size() > 1 ? m.label + " truth" : "truth", "#888", 1.0, "4,3"};
      out += svg::trace(axes, *m.truth[0], *m.truth[1], truth);
      legend.push_back({truth.label, truth.colour, truth.dash});
    }
    out += svg::trace(axes, *m.position[0], *m.position[1], named);
    legend.push_back({named.label, named.colour, named.dash});
  }
  out += svg::end_axes();
  return out + svg::legend(box.x, box.y + box.h + 48, legend, kCellWidth - 40);
}

std::string chi2_panel(const Run& r) {
  const svg::Box box = cell_box(0, 1);
  if (r.chi2 == nullptr) return svg::text(box.x, box.y, "chi2/dof: no chi2_dof column", "fill=\"#555\"");
  // The top at the 99th percentile (cold starts and lost frames would flatten the rest); the rest is clipped.
  const double p99 = quantile(*r.chi2, 0.99);
  const svg::Range y = svg::nice_range({0.0, std::isfinite(p99) ? std::max(2.0, 1.3 * p99) : 2.0});
  const double top = y.hi;
  std::size_t above = 0;
  for (const double c : *r.chi2) above += c > top ? 1 : 0;
  std::string out = series_panel(box, r, {"Fit quality", "time (s)", "chi2/dof", {}, {}},
                                 {{r.time, *r.chi2, {"chi2/dof", "#1f77b4", 1.3, ""}},
                                  {r.time, Values(r.time->size(), 1.0), {"1 (noise model right)", "#888", 1.0, "4,3"}}},
                                 y, "clip-chi2");
  if (above > 0)
    out += svg::text(box.x + box.w, box.y - 8, fmt::format("{} rows above {:g} not shown", above, top),
                     "text-anchor=\"end\" fill=\"#555\"");
  return out;
}

struct StatusKind {
  const char* name;
  const char* colour;
};
constexpr std::array<StatusKind, 4> kStatusKinds{{{"converged", "#2ca02c"},
                                                  {"lost", "#d62728"},
                                                  {"magnet_absent", "#999999"},
                                                  {"invalid_frame", "#222222"}}};

// The frame status over time: a row per kind, a bar over each run of rows of that kind.
std::string status_panel(const Run& r) {
  const svg::Box box = cell_box(1, 1);
  if (r.status == nullptr) return svg::text(box.x, box.y, "status: no status column", "fill=\"#555\"");
  svg::AxisLabels labels{"Status", "time (s)", "", {}, {}};
  std::map<std::string, std::size_t> counts;
  for (const std::string& s : *r.status) ++counts[s];
  std::vector<std::string> kinds;
  for (const StatusKind& k : kStatusKinds) kinds.push_back(k.name);
  for (const auto& [name, n] : counts)
    if (std::find(kinds.begin(), kinds.end(), name) == kinds.end()) kinds.push_back(name);
  for (std::size_t k = 0; k < kinds.size(); ++k)
    labels.y_categories.emplace_back(static_cast<double>(kinds.size() - 1 - k), kinds[k]);
  const svg::Axes axes{{box.x + 40, box.y, box.w - 40, box.h}, time_range(r), {-0.5, static_cast<double>(kinds.size()) - 0.5}};
  std::string out = svg::begin_axes(axes, labels, "clip-status");
  const Values& t = *r.time;
  const double half_frame = t.size() > 1 ? std::abs(t.back() - t.front()) / static_cast<double>(t.size() - 1) / 2 : 0.005;
  for (std::size_t i = 0; i < r.status->size();) {
    std::size_t j = i;
    while (j + 1 < r.status->size() && (*r.status)[j + 1] == (*r.status)[i]) ++j;
    const auto k = static_cast<std::size_t>(std::find(kinds.begin(), kinds.end(), (*r.status)[i]) - kinds.begin());
    const char* colour = k < kStatusKinds.size() ? kStatusKinds[k].colour : "#ff7f0e";
    const double row = static_cast<double>(kinds.size() - 1 - k);
    const double x0 = axes.px(t[i] - half_frame), x1 = axes.px(t[j] + half_frame);
    out += fmt::format("<rect class=\"status-run\" data-status=\"{}\" x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" "
                       "height=\"{:.1f}\" fill=\"{}\"/>\n",
                       svg::escape((*r.status)[i]), x0, axes.py(row + 0.35), std::max(0.6, x1 - x0),
                       axes.py(row - 0.35) - axes.py(row + 0.35), colour);
    i = j + 1;
  }
  out += svg::end_axes();
  std::vector<svg::LegendEntry> legend;
  for (std::size_t k = 0; k < kinds.size(); ++k)
    if (counts.count(kinds[k]))
      legend.push_back({fmt::format("{} {}", kinds[k], counts[kinds[k]]), k < kStatusKinds.size() ? kStatusKinds[k].colour : "#ff7f0e", ""});
  return out + svg::legend(box.x, box.y + box.h + 48, legend, kCellWidth - 40);
}

std::string moment_panel(const Run& r) {
  std::vector<Series> series;
  for (std::size_t i = 0; i < r.magnets.size(); ++i)
    if (r.magnets[i].m_abs) series.push_back({r.time, scaled(*r.magnets[i].m_abs, 1e3), magnet_style(r, i, "|m|")});
  if (series.empty()) return svg::text(cell_box(0, 2).x, cell_box(0, 2).y, "|m|: no m_abs column", "fill=\"#555\"");
  return series_panel(cell_box(0, 2), r, {"Moment |m|", "time (s)", "|m| (mA m^2)", {}, {}}, series, std::nullopt, "clip-moment");
}

std::string background_panel(const Run& r) {
  const svg::Box box = cell_box(1, 2);
  if (!r.b0[0] || !r.b0[1] || !r.b0[2]) return svg::text(box.x, box.y, "B0: no b0x_uT, b0y_uT, b0z_uT columns", "fill=\"#555\"");
  std::vector<Series> series{{r.time, norm3(r.b0), {"|B0|", "#222", 1.3, ""}}};
  for (std::size_t a = 0; a < 3; ++a)
    series.push_back({r.time, *r.b0[a], {std::string("B0") + kAxisNames[a], kAxisColours[a], 1.1, kAxisDashes[a]}});
  return series_panel(box, r, {"Background field B0", "time (s)", "B0 (uT)", {}, {}}, series, std::nullopt, "clip-b0");
}

// Position error, its Cramer-Rao bound and the fit's own 1-sigma, on a log axis.
std::string error_panel(const Run& r) {
  std::vector<Series> series;
  for (std::size_t i = 0; i < r.magnets.size(); ++i) {
    const MagnetColumns& m = r.magnets[i];
    const std::string who = r.magnets.size() > 1 ? m.label + " " : "";
    const char* colour = kMagnetColours[i % kMagnetColours.size()];
    if (m.err) series.push_back({r.time, *m.err, {who + "error |fit - truth|", colour, 1.0, ""}});
    if (m.crb) series.push_back({r.time, *m.crb, {who + "Cramer-Rao bound", "#222", 1.6, "6,3"}});
    if (const Values sigma = norm3(m.sigma); !sigma.empty()) series.push_back({r.time, sigma, {who + "fit 1-sigma", "#ff7f0e", 1.2, "2,2"}});
  }
  std::optional<svg::Range> range;
  for (const Series& s : series) {
    Values positive;
    for (const double v : s.y)
      if (v > 0.0) positive.push_back(v);
    range = svg::merged(range, svg::finite_range(positive));
  }
  svg::Range y = range.value_or(svg::Range{1e-3, 1.0});
  y.hi = std::pow(10.0, std::ceil(std::log10(y.hi)));
  y.lo = std::max(std::pow(10.0, std::floor(std::log10(y.lo))), y.hi * 1e-4);
  if (!(y.hi > y.lo)) y.lo = y.hi / 10;
  return series_panel(cell_box(0, 3), r, {"Position error and the Cramer-Rao bound", "time (s)", "mm (log scale)", {}, {}}, series,
                      y, "clip-error", true);
}

// The title, and one line each: the rows and time span, the status counts, the error against the bound.
std::string page_header(const Run& r, const PoseTable& t, const std::string& source, const std::string& title) {
  std::string out = svg::text(20, 26, title, "font-size=\"16\" font-weight=\"bold\"");
  const svg::Range span = time_range(r);
  out += svg::text(20, 46,
                   fmt::format("{}: {} rows, time {:g} .. {:g} s, {} magnet{}", source, t.rows, span.lo, span.hi,
                               r.magnets.size(), r.magnets.size() > 1 ? "s" : ""),
                   "class=\"summary\"");
  if (r.truth) {
    std::string line;
    for (const MagnetColumns& m : r.magnets) {
      if (!m.err || !m.crb) continue;
      const double e = rms(*m.err), b = rms(*m.crb);
      line += fmt::format("{}{}RMS error {:.4g} mm, RMS Cramer-Rao bound {:.4g} mm (ratio {:.2f})", line.empty() ? "" : "; ",
                          m.label.empty() ? "" : m.label + ": ", e, b, e / b);
    }
    out += svg::text(20, 64, line, "class=\"summary\"");
  }
  return out;
}

}  // namespace

std::string run_plot_svg(const PoseTable& table, const std::string& source_name, const std::string& title) {
  const Run r = find_run(table, source_name);
  const int rows = r.truth ? 4 : 3;
  std::string out = svg::document_begin(kPageWidth, kHeaderHeight + rows * kCellHeight);
  out += page_header(r, table, source_name, title);
  out += position_panel(r);
  out += trail_panel(r);
  out += chi2_panel(r);
  out += status_panel(r);
  out += moment_panel(r);
  out += background_panel(r);
  if (r.truth) out += error_panel(r);
  return out + svg::document_end();
}

std::string html_page(const std::string& title, const std::string& svg_text) {
  return fmt::format("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{0}</title>\n"
                     "<style>body {{ font-family: sans-serif; margin: 16px; background: #f6f8fa; }} "
                     "svg {{ background: white; max-width: 100%; height: auto; border: 1px solid #ddd; }}</style>\n"
                     "</head>\n<body>\n<h1>{0}</h1>\n{1}</body>\n</html>\n",
                     svg::escape(title), svg_text);
}

int run_plot(const PlotConfig& cfg) {
  const std::string ext = std::filesystem::path(cfg.output).extension().string();
  const bool html = cfg.format == PlotFormat::kHtml || (cfg.format == PlotFormat::kAuto && (ext == ".html" || ext == ".htm"));
  check_output(cfg.output, cfg.force, {}, {cfg.input});
  const PoseTable table = read_pose_table(cfg.input);
  const std::string name = std::filesystem::path(cfg.input).filename().string();
  const std::string title = cfg.title.empty() ? "magtrack run: " + name : cfg.title;
  const std::string picture = run_plot_svg(table, cfg.input, title);
  const std::string bytes = html ? html_page(title, picture) : picture;
  if (cfg.output != "-") {
    try {
      write_file_atomically(cfg.output, bytes, cfg.force ? Overwrite::kReplace : Overwrite::kRefuse);
    } catch (const Error& e) {
      throw RuntimeFailure(e.what());
    }
    return 0;
  }
  OutputFile output(cfg.output, cfg.force);
  std::fwrite(bytes.data(), 1, bytes.size(), output.get());
  output.finish();
  return 0;
}

}  // namespace magtrack::cli
