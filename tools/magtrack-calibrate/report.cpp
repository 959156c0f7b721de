#include "report.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <vector>

namespace magtrack::calibrate_tool {

namespace {

constexpr double kPanel = 230.0;   // px, one sensor's scatter panel
constexpr int kPanelsPerRow = 4;
constexpr double kMargin = 20.0;
constexpr std::size_t kMaxPoints = 700;  // per panel and kind, to keep the file small

std::string escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '&': out += "&amp;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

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

// Sensor k's field directions (output frame) on the equal-area cells: grey never visited, blue by count.
std::string coverage_panel(const Layout& l, const CalibrationSet& set, const Calibration& cal,
                           const CalibrationOptions& options, std::size_t k) {
  const CoverageMap map = coverage_map(cal, set, k, options.coverage_bands);
  const double x0 = kMargin + static_cast<double>(k % kPanelsPerRow) * kPanel;
  const double y0 = l.maps_top + static_cast<double>(k / kPanelsPerRow) * kMapPanel;
  const double cell = (kPanel - 30.0) / (2.0 * map.bands);
  std::uint32_t peak = 1;
  for (auto c : map.counts) peak = std::max(peak, c);
  std::string svg = fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\">sensor {}: field directions</text>\n", x0 + 8, y0 + 12, k);
  for (int b = 0; b < map.bands; ++b) {
    for (int j = 0; j < 2 * map.bands; ++j) {
      const std::uint32_t c = map.at(b, j);
      const double shade = c == 0 ? 0.0 : 0.25 + 0.75 * static_cast<double>(c) / static_cast<double>(peak);
      // z up the page: band 0 (z = -1) at the bottom.
      svg += fmt::format("<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"{}\" "
                         "fill-opacity=\"{:.2f}\"/>\n",
                         x0 + 8 + j * cell, y0 + 18 + (map.bands - 1 - b) * cell, cell - 0.5, cell - 0.5,
                         c == 0 ? "#cf222e" : "#0969da", c == 0 ? 0.25 : shade);
    }
  }
  svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" fill=\"#555\" font-size=\"9\">z = +1 top, -1 bottom; "
                     "azimuth -180 to 180 deg; red: never</text>\n",
                     x0 + 8, y0 + 18 + map.bands * cell + 11);
  return svg;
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
                       escape(notes[i]));
  return svg;
}

// The title, the summary line and the legend.
std::string page_header(const Layout& l, const CalibrationSet& set, const Calibration& cal, const std::string& title) {
  std::string svg = fmt::format(
      "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{:.0f}\" height=\"{:.0f}\" viewBox=\"0 0 {:.0f} {:.0f}\" "
      "font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
      l.width, l.height, l.width, l.height);
  svg += fmt::format("<text x=\"{}\" y=\"24\" font-size=\"16\" font-weight=\"bold\">{}</text>\n", kMargin, escape(title));
  svg += fmt::format(
      "<text x=\"{}\" y=\"42\">{} readings, {} sensors, B0 = {:.2f} uT ({}); verdict: <tspan fill=\"{}\" "
      "font-weight=\"bold\">{}</tspan></text>\n",
      kMargin, set.readings(), cal.size(), cal.field_magnitude_ut, cal.field_magnitude_given ? "given" : "arbitrary scale",
      cal.accepted ? "#1a7f37" : "#cf222e", cal.accepted ? "accepted" : "rejected");
  svg += fmt::format(
      "<text x=\"{}\" y=\"58\" fill=\"#555\">Readings within 0.35 B0 of each sensor's xy plane, projected on it: "
      "<tspan fill=\"#999\">raw (counts / nominal LSB per uT)</tspan>, <tspan fill=\"#0969da\">corrected T (V - O)"
      "</tspan>; the circle has radius B0.</text>\n",
      kMargin);
  return svg;
}

// Sensor k's scatter panel; its stage-1 residuals are appended to `residuals`.
std::string scatter_panel(const Layout& l, const CalibrationSet& set, const Calibration& cal, std::size_t k,
                          std::vector<double>& residuals) {
  const std::size_t nn = set.readings();
  const double b0 = cal.field_magnitude_ut;
  const double scatter_top = l.scatter_top;
  std::string svg;
  const SensorCalibration& s = cal.sensors[k];
  const double x0 = kMargin + static_cast<double>(k % kPanelsPerRow) * kPanel;
  const double y0 = scatter_top + static_cast<double>(k / kPanelsPerRow) * kPanel;
  const double cx = x0 + kPanel / 2, cy = y0 + kPanel / 2 + 6;
  const double scale = (kPanel / 2 - 22) / (1.25 * b0);  // px per uT
  const int id = k < cal.ids.size() ? cal.ids[k] : static_cast<int>(k);
  svg += fmt::format("<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"none\" "
                     "stroke=\"#ddd\"/>\n",
                     x0 + 2, y0 + 2, kPanel - 4, kPanel - 4);
  svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" font-weight=\"bold\">sensor {} (id {}){}</text>\n", x0 + 8,
                     y0 + 16, k, id, s.accepted ? "" : " REJECTED");
  svg += fmt::format("<line x1=\"{0:.1f}\" y1=\"{1:.1f}\" x2=\"{2:.1f}\" y2=\"{1:.1f}\" stroke=\"#eee\"/>"
                     "<line x1=\"{3:.1f}\" y1=\"{4:.1f}\" x2=\"{3:.1f}\" y2=\"{5:.1f}\" stroke=\"#eee\"/>\n",
                     x0 + 6, cy, x0 + kPanel - 6, cx, y0 + 22, y0 + kPanel - 6);
  svg += fmt::format("<circle cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"{:.1f}\" fill=\"none\" stroke=\"#1a7f37\" "
                     "stroke-dasharray=\"3,3\"/>\n",
                     cx, cy, b0 * scale);
  const bool fitted = sensor_fitted(s);
  const Eigen::Matrix3d t_ut = s.T * 1e6;
  std::string raw_pts, cor_pts;
  std::size_t drawn = 0;
  const std::size_t step = std::max<std::size_t>(1, nn / (3 * kMaxPoints));
  for (std::size_t n = 0; n < nn; n += 1) {
    if (set.is_saturated(n, k)) continue;
    const Eigen::Vector3d v(set.count(n, k, 0), set.count(n, k, 1), set.count(n, k, 2));
    const Eigen::Vector3d b = t_ut * (v - s.offset);
    if (fitted) residuals.push_back(b0 - b.norm());
    if (n % step != 0 || drawn >= kMaxPoints) continue;
    const Eigen::Vector3d raw = v / set.lsb_per_ut;
    const Eigen::Vector3d plane = fitted ? b : raw;
    if (std::abs(plane(2)) > 0.35 * b0) continue;
    ++drawn;
    raw_pts += fmt::format("M{:.1f} {:.1f}h0", cx + raw(0) * scale, cy - raw(1) * scale);
    if (fitted) cor_pts += fmt::format("M{:.1f} {:.1f}h0", cx + b(0) * scale, cy - b(1) * scale);
  }
  svg += fmt::format("<path d=\"{}\" stroke=\"#999\" stroke-width=\"2.2\" stroke-linecap=\"round\"/>\n", raw_pts);
  if (fitted)
    svg += fmt::format("<path d=\"{}\" stroke=\"#0969da\" stroke-width=\"2.2\" stroke-linecap=\"round\"/>\n", cor_pts);
  svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" fill=\"#555\">res {:.3f} uT, cover {:.2f}</text>\n", x0 + 8,
                     y0 + kPanel - 10, s.residual_rms_ut, s.coverage);
  return svg;
}

// The histogram of the stage-1 residuals of every fitted sensor (left half).
std::string residual_histogram(const Layout& l, const std::vector<double>& residuals) {
  const double width = l.width, charts_top = l.charts_top, chart_h = l.chart_h;
  std::string svg;
  const double hx = kMargin, hw = width / 2 - 2 * kMargin, hy = charts_top;
  svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" font-weight=\"bold\">Stage-1 residuals B0 - |b| (uT), all fitted "
                     "sensors</text>\n",
                     hx, hy);
  if (!residuals.empty()) {
    const double lim = std::max(1e-6, std::max(std::abs(percentile(residuals, 0.002)), std::abs(percentile(residuals, 0.998))));
    constexpr int kBins = 41;
    std::vector<std::size_t> bins(kBins, 0);
    std::size_t outside = 0;
    for (double r : residuals) {
      const double f = (r + lim) / (2 * lim) * kBins;
      if (f < 0 || f >= kBins) {
        ++outside;
        continue;
      }
      ++bins[static_cast<std::size_t>(f)];
    }
    const std::size_t peak = std::max<std::size_t>(1, *std::max_element(bins.begin(), bins.end()));
    const double base = hy + chart_h - 10, top = hy + 14, bw = hw / kBins;
    for (int i = 0; i < kBins; ++i) {
      const double h = (base - top) * static_cast<double>(bins[static_cast<std::size_t>(i)]) / static_cast<double>(peak);
      svg += fmt::format("<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"#0969da\"/>\n",
                         hx + i * bw, base - h, std::max(0.5, bw - 1), h);
    }
    svg += fmt::format("<line x1=\"{:.1f}\" y1=\"{:.1f}\" x2=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"black\"/>\n", hx, base,
                       hx + hw, base);
    svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\">{:.3f}</text><text x=\"{:.1f}\" y=\"{:.1f}\" "
                       "text-anchor=\"middle\">0</text><text x=\"{:.1f}\" y=\"{:.1f}\" text-anchor=\"end\">{:.3f}</text>\n",
                       hx, base + 14, -lim, hx + hw / 2, base + 14, hx + hw, base + 14, lim);
    svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" fill=\"#555\">{} residuals{}</text>\n", hx, base + 30,
                       residuals.size(), outside ? fmt::format(", {} outside the plotted range", outside) : "");
  }

  return svg;
}

// sqrt(E_k) per sensor against the alert threshold (right half).
std::string consistency_chart(const Layout& l, const Calibration& cal, const CalibrationOptions& options) {
  const std::size_t kk = cal.size();
  const double width = l.width, charts_top = l.charts_top, chart_h = l.chart_h;
  std::string svg;
  const double ex = width / 2 + kMargin, ew = width / 2 - 2 * kMargin, ey = charts_top;
  svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" font-weight=\"bold\">Consistency sqrt(E_k) (Eq. 4), uT</text>\n",
                     ex, ey);
  std::vector<double> rms(kk, 0.0);
  std::vector<double> finite;
  for (std::size_t k = 0; k < kk; ++k) {
    rms[k] = std::sqrt(cal.sensors[k].consistency) * 1e6;
    if (std::isfinite(rms[k])) finite.push_back(rms[k]);
  }
  const double median = percentile(finite, 0.5);
  const double threshold = std::max(options.consistency_alert_ut, options.consistency_alert_factor * median);
  double top_value = threshold * 1.2;
  for (double r : finite) top_value = std::max(top_value, r * 1.05);
  const double base = ey + chart_h - 10, top = ey + 14;
  const double bw = ew / static_cast<double>(std::max<std::size_t>(kk, 1));
  for (std::size_t k = 0; k < kk; ++k) {
    const double v = std::isfinite(rms[k]) ? rms[k] : 0.0;
    const double h = (base - top) * v / top_value;
    const bool alert = cal.sensors[k].consistency_alert;
    svg += fmt::format("<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"{}\"/>\n",
                       ex + static_cast<double>(k) * bw + 4, base - h, bw - 8, h, alert ? "#cf222e" : "#1a7f37");
    svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" text-anchor=\"middle\">{}</text>"
                       "<text x=\"{:.1f}\" y=\"{:.1f}\" text-anchor=\"middle\" font-size=\"9\">{}</text>\n",
                       ex + (static_cast<double>(k) + 0.5) * bw, base + 14, k, ex + (static_cast<double>(k) + 0.5) * bw,
                       base - h - 3, std::isfinite(rms[k]) ? fmt::format("{:.2f}", rms[k]) : std::string("n/a"));
  }
  const double ty = base - (base - top) * threshold / top_value;
  svg += fmt::format("<line x1=\"{:.1f}\" y1=\"{:.1f}\" x2=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"#cf222e\" "
                     "stroke-dasharray=\"5,3\"/><text x=\"{:.1f}\" y=\"{:.1f}\" fill=\"#cf222e\" text-anchor=\"end\">"
                     "alert above {:.2f} uT</text>\n",
                     ex, ty, ex + ew, ty, ex + ew, ty - 4, threshold);
  svg += fmt::format("<line x1=\"{:.1f}\" y1=\"{:.1f}\" x2=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"black\"/>\n", ex, base,
                     ex + ew, base);
  svg += fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" fill=\"#555\">sensor index</text>\n", ex, base + 30);
  return svg;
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
  svg += "</svg>\n";
  return svg;
}

}  // namespace magtrack::calibrate_tool
