#include "report.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "svg_plot.hpp"

namespace magtrack::calibrate_tool {

namespace {

namespace svg = tools::svg;

constexpr double kPanel = 230.0;   // px, one sensor's scatter panel
constexpr int kPanelsPerRow = 4;
constexpr double kMargin = 20.0;
constexpr std::size_t kMaxPoints = 700;  // per panel and kind, to keep the file small

bool sensor_fitted(const SensorCalibration& s) { return s.T(0, 0) != 1.0 || s.T(1, 1) != 1.0; }

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const auto i = static_cast<std::size_t>(q * static_cast<double>(v.size() - 1));
  return v[i];
}

// Where the parts of the page go.
struct Layout {
  std::size_t rows = 0;
  double width = 0, scatter_top = 70.0, maps_top = 0, charts_top = 0, chart_h = 240.0, notes_top = 0, height = 0;
};

constexpr double kMapPanel = 150.0;  // px, one sensor's coverage map (height)
constexpr double kNoteLine = 14.0;

Layout layout_for(std::size_t sensors, std::size_t notes) {
  Layout l;
  l.rows = (sensors + kPanelsPerRow - 1) / kPanelsPerRow;
  l.width = 2 * kMargin + kPanelsPerRow * kPanel;
  l.maps_top = l.scatter_top + static_cast<double>(l.rows) * kPanel + 24.0;
  l.charts_top = l.maps_top + static_cast<double>(l.rows) * kMapPanel + 30.0;
  l.notes_top = l.charts_top + l.chart_h + 60.0;
  l.height = l.notes_top + static_cast<double>(notes) * kNoteLine + 20.0;
  return l;
}

// Sensor k's field directions (output frame) on the equal-area cells: red never visited, blue by count;
// ticks: z on the left, azimuth (deg) below.
std::string coverage_panel(const Layout& l, const CalibrationSet& set, const Calibration& cal,
                           const CalibrationOptions& options, std::size_t k) {
  const CoverageMap map = coverage_map(cal, set, k, options.coverage_bands);
  const double x0 = kMargin + static_cast<double>(k % kPanelsPerRow) * kPanel;
  const double y0 = l.maps_top + static_cast<double>(k / kPanelsPerRow) * kMapPanel;
  const double gx = x0 + 24, gy = y0 + 18;  // the grid's top left corner
  const double cell = (kPanel - 40.0) / (2.0 * map.bands);
  std::uint32_t peak = 1;
  for (auto c : map.counts) peak = std::max(peak, c);
  std::string out = fmt::format("<g class=\"coverage\" data-sensor=\"{}\" data-peak=\"{}\">\n", k, peak);
  out += svg::text(x0 + 8, y0 + 12, fmt::format("sensor {}: field directions (z, azimuth)", k));
  for (int b = 0; b < map.bands; ++b) {
    for (int j = 0; j < 2 * map.bands; ++j) {
      const std::uint32_t c = map.at(b, j);
      const double shade = c == 0 ? 0.0 : 0.25 + 0.75 * static_cast<double>(c) / static_cast<double>(peak);
      // z up the page: band 0 (z = -1) at the bottom.
      out += fmt::format("<rect class=\"cell\" data-count=\"{}\" x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" "
                         "height=\"{:.1f}\" fill=\"{}\" fill-opacity=\"{:.2f}\"/>\n",
                         c, gx + j * cell, gy + (map.bands - 1 - b) * cell, cell - 0.5, cell - 0.5,
                         c == 0 ? "#cf222e" : "#0969da", c == 0 ? 0.25 : shade);
    }
  }
  const double gh = map.bands * cell, gw = 2 * map.bands * cell;
  for (const auto& [z, label] : {std::pair{1.0, "+1"}, {0.0, "0"}, {-1.0, "-1"}})
    out += svg::text(gx - 3, gy + gh * (1 - z) / 2 + 3.5, label,
                     fmt::format("class=\"tick\" data-value=\"{:g}\" text-anchor=\"end\" font-size=\"9\"", z));
  for (const double az : {-180.0, -90.0, 0.0, 90.0, 180.0})
    out += svg::text(gx + gw * (az + 180) / 360, gy + gh + 10, fmt::format("{:g}", az),
                     fmt::format("class=\"tick\" data-value=\"{:g}\" text-anchor=\"middle\" font-size=\"9\"", az));
  return out + "</g>\n";
}

// The precision verdicts and the advice, one line each.
std::vector<std::string> report_notes(const Calibration& cal) {
  std::vector<std::string> notes;
  for (const auto& r : cal.reasons) notes.push_back("rejected: " + r);
  for (const auto& g : cal.guidance) notes.push_back("to do: " + g);
  for (std::size_t k = 0; k < cal.size(); ++k) {
    const SensorCalibration& s = cal.sensors[k];
    notes.push_back(fmt::format("sensor {} 1-sigma: offset {:.1f} nT, gain {:.4f} %, non-orthogonality {:.4f} deg, "
                                "rotation {:.4f} deg (largest axis){}",
                                k, 1e3 * s.sigma_offset_ut.maxCoeff(), 100 * s.sigma_gain.maxCoeff(),
                                s.sigma_non_orthogonality_deg.maxCoeff(), s.sigma_rotation_deg.maxCoeff(),
                                cal.temperature_compensated
                                    ? fmt::format("; drift offset {:.1f} nT/C, gain {:.4f} %/C",
                                                  1e3 * s.offset_drift_ut_per_c.cwiseAbs().maxCoeff(),
                                                  100 * s.gain_drift_per_c.cwiseAbs().maxCoeff())
                                    : std::string()));
  }
  return notes;
}

std::string notes_block(const Layout& l, const std::vector<std::string>& notes) {
  std::string svg = fmt::format("<text x=\"{}\" y=\"{:.1f}\" font-weight=\"bold\">Precision and advice</text>\n",
                                kMargin, l.notes_top - 4);
  for (std::size_t i = 0; i < notes.size(); ++i)
    svg += fmt::format("<text x=\"{}\" y=\"{:.1f}\" fill=\"{}\">{}</text>\n", kMargin,
                       l.notes_top + kNoteLine * static_cast<double>(i + 1), notes[i].starts_with("rejected") ? "#cf222e" : "#333",
                       svg::escape(notes[i]));
  return svg;
}

// The title, the summary line and the legend.
std::string page_header(const Layout& l, const CalibrationSet& set, const Calibration& cal, const std::string& title) {
  std::string svg = svg::document_begin(l.width, l.height);
  svg += fmt::format("<text x=\"{}\" y=\"24\" font-size=\"16\" font-weight=\"bold\">{}</text>\n", kMargin, svg::escape(title));
  // Without --field-uT the field's modulus is a unit of the solve, not a measurement: no uT figure then.
  const std::string field = cal.field_magnitude_given
                                ? fmt::format("B0 = {:.2f} uT (given)", cal.field_magnitude_ut)
                                : std::string("B0 of arbitrary scale (no --field-uT: gains relative)");
  svg += fmt::format(
      "<text x=\"{}\" y=\"42\">{} readings, {} sensors, {}; verdict: <tspan fill=\"{}\" "
      "font-weight=\"bold\">{}</tspan></text>\n",
      kMargin, set.readings(), cal.size(), svg::escape(field), cal.accepted ? "#1a7f37" : "#cf222e",
      cal.accepted ? "accepted" : "rejected");
  svg += fmt::format(
      "<text x=\"{}\" y=\"58\" fill=\"#555\">Readings within 0.35 B0 of each sensor's xy plane, projected on it: "
      "<tspan fill=\"#999\">raw (counts / nominal LSB per uT)</tspan>, <tspan fill=\"#0969da\">corrected T (V - O)"
      "</tspan>; the circle has radius B0.</text>\n",
      kMargin);
  return svg;
}

// The median |raw reading| of sensor k, uT (the scale of a sensor without a fit).
double median_raw_ut(const CalibrationSet& set, std::size_t k) {
  std::vector<double> m;
  for (std::size_t n = 0; n < set.readings(); ++n)
    if (!set.is_saturated(n, k))
      m.push_back(Eigen::Vector3d(set.count(n, k, 0), set.count(n, k, 1), set.count(n, k, 2)).norm() / set.lsb_per_ut);
  const double v = percentile(m, 0.5);
  return v > 0.0 ? v : 1.0;
}

// Sensor k's scatter panel with uT ticks; its stage-1 residuals are appended to `residuals`. An accepted
// sensor: the readings near its xy plane, raw and corrected, and the circle of radius B0. A rejected one
// (with or without a fit): every raw reading, projected, and the circle of their median magnitude, so
// one sees what it read (a stuck axis is a line, a field that only turned in a plane an arc).
std::string scatter_panel(const Layout& l, const CalibrationSet& set, const Calibration& cal, std::size_t k,
                          std::vector<double>& residuals) {
  const std::size_t nn = set.readings();
  const SensorCalibration& s = cal.sensors[k];
  // A rejected sensor's fit (if any) is not to be trusted: what it read is what tells why.
  const bool has_fit = sensor_fitted(s) && cal.field_magnitude_ut > 0.0;
  const bool fitted = s.accepted && has_fit;
  const double b0 = cal.field_magnitude_ut;
  const double ring = fitted ? b0 : median_raw_ut(set, k);
  const double x0 = kMargin + static_cast<double>(k % kPanelsPerRow) * kPanel;
  const double y0 = l.scatter_top + static_cast<double>(k / kPanelsPerRow) * kPanel;
  const int id = k < cal.ids.size() ? cal.ids[k] : static_cast<int>(k);
  std::string out = fmt::format("<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"none\" "
                                "stroke=\"#ddd\"/>\n",
                                x0 + 2, y0 + 2, kPanel - 4, kPanel - 4);
  out += svg::text(x0 + 8, y0 + 16, fmt::format("sensor {} (id {}){}", k, id, s.accepted ? "" : " REJECTED"),
                   "font-weight=\"bold\"");
  const svg::Range range = svg::nice_range({-1.25 * ring, 1.25 * ring}, 4);
  const double side = kPanel - 78;
  const svg::Axes axes{{x0 + 50, y0 + 26, side, side}, range, range, false};
  out += svg::begin_axes(axes, {"", "x (uT)", "y (uT)", {}, {}}, fmt::format("clip-sensor{}", k), 3);
  out += fmt::format("<circle cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"{:.1f}\" fill=\"none\" stroke=\"#1a7f37\" "
                     "stroke-dasharray=\"3,3\"/>\n",
                     axes.px(0), axes.py(0), axes.px(ring) - axes.px(0));
  const Eigen::Matrix3d t_ut = s.T * 1e6;
  std::string raw_pts, cor_pts;
  std::size_t drawn = 0;
  const std::size_t step = std::max<std::size_t>(1, nn / (3 * kMaxPoints));
  for (std::size_t n = 0; n < nn; n += 1) {
    if (set.is_saturated(n, k)) continue;
    const Eigen::Vector3d v(set.count(n, k, 0), set.count(n, k, 1), set.count(n, k, 2));
    const Eigen::Vector3d b = t_ut * (v - s.offset);
    if (has_fit && std::isfinite(b.norm())) residuals.push_back(b0 - b.norm());
    if (n % step != 0 || drawn >= kMaxPoints) continue;
    const Eigen::Vector3d raw = v / set.lsb_per_ut;
    if (fitted && std::abs(b(2)) > 0.35 * b0) continue;
    ++drawn;
    raw_pts += fmt::format("M{:.1f} {:.1f}h0", axes.px(raw(0)), axes.py(raw(1)));
    if (fitted) cor_pts += fmt::format("M{:.1f} {:.1f}h0", axes.px(b(0)), axes.py(b(1)));
  }
  out += fmt::format("<path class=\"raw\" data-points=\"{}\" d=\"{}\" stroke=\"#999\" stroke-width=\"2.2\" "
                     "stroke-linecap=\"round\"/>\n",
                     drawn, raw_pts);
  if (fitted)
    out += fmt::format("<path class=\"corrected\" d=\"{}\" stroke=\"#0969da\" stroke-width=\"2.2\" "
                       "stroke-linecap=\"round\"/>\n",
                       cor_pts);
  out += svg::end_axes();
  out += svg::text(x0 + 8, y0 + kPanel - 6,
                   fitted ? fmt::format("res {:.3f} uT, cover {:.2f}", s.residual_rms_ut, s.coverage)
                          : fmt::format("raw only, ring {:.1f} uT", ring),
                   "fill=\"#555\"");
  return out;
}

// The histogram of the stage-1 residuals of every fitted sensor (left half), counts on the y axis.
std::string residual_histogram(const Layout& l, const std::vector<double>& residuals) {
  const double hx = kMargin, hw = l.width / 2 - 2 * kMargin, hy = l.charts_top;
  const std::string title = "Stage-1 residuals B0 - |b| (uT), all fitted sensors";
  if (residuals.empty())
    return svg::text(hx, hy, title, "font-weight=\"bold\"") +
           svg::text(hx, hy + 20, "no sensor was fitted: no residuals (the reasons are below)", "fill=\"#cf222e\"");
  const double lim =
      std::max(1e-6, std::max(std::abs(percentile(residuals, 0.002)), std::abs(percentile(residuals, 0.998))));
  const svg::Range xr = svg::nice_range({-lim, lim});
  constexpr int kBins = 41;
  std::vector<std::size_t> bins(kBins, 0);
  std::size_t outside = 0;
  for (double r : residuals) {
    const double f = (r - xr.lo) / xr.span() * kBins;
    if (!(f >= 0 && f < kBins)) {  // NaN too: never cast to an index
      ++outside;
      continue;
    }
    ++bins[static_cast<std::size_t>(f)];
  }
  const std::size_t peak = std::max<std::size_t>(1, *std::max_element(bins.begin(), bins.end()));
  const svg::Axes axes{{hx + 52, hy + 14, hw - 60, l.chart_h - 60}, xr, svg::nice_range({0.0, static_cast<double>(peak)}),
                       false};
  std::string out = svg::begin_axes(axes, {title, "B0 - |b| (uT)", "count", {}, {}}, "clip-histogram");
  const double bw = xr.span() / kBins;
  for (int i = 0; i < kBins; ++i) {
    const double lo = xr.lo + i * bw, count = static_cast<double>(bins[static_cast<std::size_t>(i)]);
    out += fmt::format("<rect class=\"bar\" data-count=\"{}\" x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" "
                       "height=\"{:.1f}\" fill=\"#0969da\"/>\n",
                       bins[static_cast<std::size_t>(i)], axes.px(lo) + 0.5, axes.py(count),
                       std::max(0.5, axes.px(lo + bw) - axes.px(lo) - 1), axes.py(0) - axes.py(count));
  }
  out += svg::end_axes();
  out += svg::text(hx, hy + l.chart_h + 4,
                   fmt::format("{} residuals in {} bins of {:.3g} uT{}", residuals.size(), kBins, bw,
                               outside ? fmt::format(", {} outside the plotted range", outside) : ""),
                   "fill=\"#555\"");
  return out;
}

// sqrt(E_k) per sensor against the alert threshold (right half).
std::string consistency_chart(const Layout& l, const Calibration& cal, const CalibrationOptions& options) {
  const std::size_t kk = cal.size();
  const double ex = l.width / 2 + kMargin, ew = l.width / 2 - 2 * kMargin, ey = l.charts_top;
  std::vector<double> rms(kk, 0.0);
  std::vector<double> finite;
  for (std::size_t k = 0; k < kk; ++k) {
    rms[k] = std::sqrt(cal.sensors[k].consistency) * 1e6;
    if (std::isfinite(rms[k])) finite.push_back(rms[k]);
  }
  // The line the consistency test drew (a calibration that calibrate() did not just compute has none:
  // then the options' fixed floor).
  const double threshold =
      std::isfinite(cal.consistency_threshold_ut) ? cal.consistency_threshold_ut : options.consistency_alert_ut;
  double top_value = threshold * 1.2;
  for (double r : finite) top_value = std::max(top_value, r * 1.05);
  svg::AxisLabels labels{"Consistency sqrt(E_k) (Eq. 4), uT", "sensor index", "sqrt(E_k) (uT)", {}, {}};
  for (std::size_t k = 0; k < kk; ++k) labels.x_categories.emplace_back(static_cast<double>(k), std::to_string(k));
  const svg::Axes axes{{ex + 52, ey + 14, ew - 60, l.chart_h - 60},
                       {-0.5, static_cast<double>(std::max<std::size_t>(kk, 1)) - 0.5},
                       svg::nice_range({0.0, top_value}),
                       false};
  std::string out = svg::begin_axes(axes, labels, "clip-consistency");
  for (std::size_t k = 0; k < kk; ++k) {
    const double v = std::isfinite(rms[k]) ? rms[k] : 0.0, x = static_cast<double>(k);
    const bool alert = cal.sensors[k].consistency_alert;
    out += fmt::format("<rect class=\"bar\" x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"{}\"/>\n",
                       axes.px(x - 0.35), axes.py(v), axes.px(x + 0.35) - axes.px(x - 0.35), axes.py(0) - axes.py(v),
                       alert ? "#cf222e" : "#1a7f37");
    out += svg::text(axes.px(x), axes.py(v) - 3, std::isfinite(rms[k]) ? fmt::format("{:.2f}", rms[k]) : "no fit",
                     "text-anchor=\"middle\" font-size=\"9\"");
  }
  const double ty = axes.py(threshold);
  out += fmt::format("<line x1=\"{:.1f}\" y1=\"{:.1f}\" x2=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"#cf222e\" "
                     "stroke-dasharray=\"5,3\"/>\n",
                     axes.box.x, ty, axes.box.x + axes.box.w, ty);
  out += svg::text(axes.box.x + axes.box.w - 4, ty - 4, fmt::format("alert above {:.2f} uT", threshold),
                   "fill=\"#cf222e\" text-anchor=\"end\"");
  return out + svg::end_axes();
}

}  // namespace

std::string svg_report(const CalibrationSet& set, const Calibration& cal, const CalibrationOptions& options,
                       const std::string& title) {
  const std::vector<std::string> notes = report_notes(cal);
  const Layout l = layout_for(cal.size(), notes.size());
  std::string svg = page_header(l, set, cal, title);
  std::vector<double> residuals;
  for (std::size_t k = 0; k < cal.size(); ++k) svg += scatter_panel(l, set, cal, k, residuals);
  for (std::size_t k = 0; k < cal.size(); ++k) svg += coverage_panel(l, set, cal, options, k);
  svg += residual_histogram(l, residuals);
  svg += consistency_chart(l, cal, options);
  svg += notes_block(l, notes);
  return svg + svg::document_end();
}

}  // namespace magtrack::calibrate_tool
