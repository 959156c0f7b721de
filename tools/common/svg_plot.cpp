#include "svg_plot.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>

namespace magtrack::tools::svg {

std::string escape(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (const char c : text) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&apos;"; break;
      default: {
        const auto u = static_cast<unsigned char>(c);
        out += (u < 0x20 && c != '\t' && c != '\n') || u == 0x7f ? '?' : c;
      }
    }
  }
  return out;
}

std::optional<Range> finite_range(std::span<const double> values) {
  std::optional<Range> r;
  for (const double v : values) {
    if (!std::isfinite(v)) continue;
    if (!r) r = Range{v, v};
    r->lo = std::min(r->lo, v);
    r->hi = std::max(r->hi, v);
  }
  return r;
}

std::optional<Range> merged(std::optional<Range> a, std::optional<Range> b) {
  if (!a) return b;
  if (!b) return a;
  return Range{std::min(a->lo, b->lo), std::max(a->hi, b->hi)};
}

double nice_step(double span, int target) {
  if (!(span > 0.0) || !std::isfinite(span)) return 1.0;
  const double raw = span / std::max(1, target);
  const double decade = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / decade;
  const double m = f < 1.5 ? 1.0 : (f < 3.5 ? 2.0 : (f < 7.5 ? 5.0 : 10.0));
  return m * decade;
}

Range nice_range(Range r, int target) {
  if (!(r.span() > 0.0)) {
    const double half = r.lo == 0.0 ? 1.0 : std::abs(r.lo) * 0.1;
    r = {r.lo - half, r.hi + half};
  }
  const double step = nice_step(r.span(), target);
  // A hair of tolerance keeps a value that is a multiple (up to rounding) from adding a step.
  return {std::floor(r.lo / step + 1e-9) * step, std::ceil(r.hi / step - 1e-9) * step};
}

std::vector<double> nice_ticks(Range r, int target) {
  std::vector<double> ticks;
  const double step = nice_step(r.span(), target);
  if (!(r.span() > 0.0)) return {r.lo};
  const double first = std::ceil(r.lo / step - 1e-9);
  for (double k = first; k * step <= r.hi + 1e-9 * step && ticks.size() < 100; k += 1.0) {
    const double v = k * step;
    ticks.push_back(std::abs(v) < 1e-12 * step ? 0.0 : v);  // no "-0"
  }
  return ticks;
}

std::vector<double> log_ticks(Range r) {
  std::vector<double> decades, all;
  if (!(r.lo > 0.0) || !(r.hi >= r.lo)) return all;
  const int first = static_cast<int>(std::floor(std::log10(r.lo))), last = static_cast<int>(std::ceil(std::log10(r.hi)));
  for (int e = first; e <= last && e - first < 40; ++e) {
    for (const double m : {1.0, 2.0, 5.0}) {
      const double v = m * std::pow(10.0, e);
      if (v < r.lo * (1 - 1e-9) || v > r.hi * (1 + 1e-9)) continue;
      all.push_back(v);
      if (m == 1.0) decades.push_back(v);
    }
  }
  return decades.size() >= 3 ? decades : all;
}

std::string tick_label(double value, double step) {
  if (value == 0.0) return "0";
  const double a = std::abs(value);
  if (a >= 1e6 || step < 1e-4) return fmt::format("{:g}", value);
  const int decimals = step >= 1.0 ? 0 : static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
  return fmt::format("{:.{}f}", value, decimals);
}

double Axes::px(double data_x) const { return box.x + (data_x - x.lo) / x.span() * box.w; }

double Axes::py(double data_y) const {
  if (log_y) {
    const double v = std::max(data_y, y.lo * 1e-3);
    return box.y + box.h - (std::log10(v) - std::log10(y.lo)) / (std::log10(y.hi) - std::log10(y.lo)) * box.h;
  }
  return box.y + box.h - (data_y - y.lo) / y.span() * box.h;
}

std::string document_begin(double width, double height) {
  return fmt::format(
      "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{0:.0f}\" height=\"{1:.0f}\" viewBox=\"0 0 {0:.0f} {1:.0f}\" "
      "font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n",
      width, height);
}

std::string document_end() { return "</svg>\n"; }

std::string text(double x, double y, std::string_view content, std::string_view attributes) {
  return fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\"{}{}>{}</text>\n", x, y, attributes.empty() ? "" : " ", attributes,
                     escape(content));
}

namespace {

// One tick: its grid line across the plot, its mark and its label.
std::string x_tick(const Axes& a, double v, const std::string& label) {
  const double x = a.px(v), bottom = a.box.y + a.box.h;
  return fmt::format("<line x1=\"{0:.1f}\" y1=\"{1:.1f}\" x2=\"{0:.1f}\" y2=\"{2:.1f}\" stroke=\"#eee\"/>"
                     "<line x1=\"{0:.1f}\" y1=\"{2:.1f}\" x2=\"{0:.1f}\" y2=\"{3:.1f}\" stroke=\"#333\"/>\n",
                     x, a.box.y, bottom, bottom + 4) +
         text(x, bottom + 15, label,
              fmt::format("class=\"tick x-tick\" data-value=\"{:g}\" text-anchor=\"middle\"", v));
}

std::string y_tick(const Axes& a, double v, const std::string& label) {
  const double y = a.py(v);
  return fmt::format("<line x1=\"{0:.1f}\" y1=\"{2:.1f}\" x2=\"{1:.1f}\" y2=\"{2:.1f}\" stroke=\"#eee\"/>"
                     "<line x1=\"{3:.1f}\" y1=\"{2:.1f}\" x2=\"{0:.1f}\" y2=\"{2:.1f}\" stroke=\"#333\"/>\n",
                     a.box.x, a.box.x + a.box.w, y, a.box.x - 4) +
         text(a.box.x - 6, y + 3.5, label,
              fmt::format("class=\"tick y-tick\" data-value=\"{:g}\" text-anchor=\"end\"", v));
}

std::string ticks(const Axes& a, const AxisLabels& labels, int target) {
  std::string svg;
  if (!labels.x_categories.empty()) {
    for (const auto& [v, label] : labels.x_categories) svg += x_tick(a, v, label);
  } else {
    const std::vector<double> xs = nice_ticks(a.x, target);
    const double xstep = xs.size() > 1 ? xs[1] - xs[0] : nice_step(a.x.span(), target);
    for (const double v : xs) svg += x_tick(a, v, tick_label(v, xstep));
  }
  if (!labels.y_categories.empty()) {
    for (const auto& [v, label] : labels.y_categories) svg += y_tick(a, v, label);
  } else if (a.log_y) {
    for (const double v : log_ticks(a.y)) svg += y_tick(a, v, fmt::format("{:g}", v));
  } else {
    const std::vector<double> ys = nice_ticks(a.y, target);
    const double ystep = ys.size() > 1 ? ys[1] - ys[0] : nice_step(a.y.span(), target);
    for (const double v : ys) svg += y_tick(a, v, tick_label(v, ystep));
  }
  return svg;
}

}  // namespace

std::string begin_axes(const Axes& a, const AxisLabels& labels, std::string_view clip_id, int tick_target) {
  const Box& b = a.box;
  std::string svg = fmt::format("<g class=\"axes\" data-title=\"{}\" data-x-min=\"{:.17g}\" data-x-max=\"{:.17g}\" "
                                "data-y-min=\"{:.17g}\" data-y-max=\"{:.17g}\" data-log-y=\"{}\" "
                                "data-box=\"{:g} {:g} {:g} {:g}\">\n",
                                escape(labels.title), a.x.lo, a.x.hi, a.y.lo, a.y.hi, a.log_y ? 1 : 0, b.x, b.y, b.w, b.h);
  if (!labels.title.empty()) svg += text(b.x, b.y - 8, labels.title, "font-weight=\"bold\"");
  svg += ticks(a, labels, tick_target);
  svg += fmt::format("<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"none\" stroke=\"#333\"/>\n",
                     b.x, b.y, b.w, b.h);
  svg += text(b.x + b.w / 2, b.y + b.h + 30, labels.x, "class=\"axis-label\" text-anchor=\"middle\"");
  svg += text(0, 0, labels.y,
              fmt::format("class=\"axis-label\" text-anchor=\"middle\" transform=\"translate({:.1f},{:.1f}) rotate(-90)\"",
                          b.x - 44, b.y + b.h / 2));
  svg += fmt::format("<clipPath id=\"{0}\"><rect x=\"{1:.1f}\" y=\"{2:.1f}\" width=\"{3:.1f}\" height=\"{4:.1f}\"/>"
                     "</clipPath>\n<g clip-path=\"url(#{0})\">\n",
                     escape(clip_id), b.x, b.y, b.w, b.h);
  return svg;
}

std::string end_axes() { return "</g>\n</g>\n"; }

std::string trace(const Axes& a, std::span<const double> xs, std::span<const double> ys, const TraceStyle& style,
                  std::size_t max_points) {
  const std::size_t n = std::min(xs.size(), ys.size());
  const std::size_t stride = std::max<std::size_t>(1, (n + max_points - 1) / std::max<std::size_t>(1, max_points));
  std::string d;
  bool pen_down = false;
  for (std::size_t i = 0; i < n; i += stride) {
    if (!std::isfinite(xs[i]) || !std::isfinite(ys[i]) || (a.log_y && !(ys[i] > 0.0))) {
      pen_down = false;
      continue;
    }
    fmt::format_to(std::back_inserter(d), "{}{:.1f} {:.1f}", pen_down ? " L" : (d.empty() ? "M" : " M"), a.px(xs[i]),
                   a.py(ys[i]));
    pen_down = true;
  }
  return fmt::format("<path class=\"trace\" data-label=\"{}\" d=\"{}\" fill=\"none\" stroke=\"{}\" "
                     "stroke-width=\"{:.2g}\" stroke-linejoin=\"round\"{}/>\n",
                     escape(style.label), d, escape(style.colour), style.width,
                     style.dash.empty() ? std::string() : fmt::format(" stroke-dasharray=\"{}\"", escape(style.dash)));
}

std::string legend(double x, double y, std::span<const LegendEntry> entries, double max_width) {
  std::string svg = "<g class=\"legend\">\n";
  const double left = x;
  for (const LegendEntry& e : entries) {
    const double width = 34 + 6.2 * static_cast<double>(e.label.size());
    if (max_width > 0.0 && x > left && x + width - 12 > left + max_width) {
      x = left;
      y += 14;
    }
    svg += fmt::format("<line x1=\"{:.1f}\" y1=\"{:.1f}\" x2=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"{}\" stroke-width=\"2\"{}/>",
                       x, y - 4, x + 18, y - 4, escape(e.colour),
                       e.dash.empty() ? std::string() : fmt::format(" stroke-dasharray=\"{}\"", escape(e.dash)));
    svg += text(x + 22, y, e.label, "class=\"legend-label\"");
    x += width;
  }
  return svg + "</g>\n";
}

std::string ramp_colour(double fraction) {
  // Five stops of matplotlib's viridis (a published colour table), linearly interpolated.
  static constexpr std::array<std::array<double, 3>, 5> kStops{{{68, 1, 84}, {59, 82, 139}, {33, 145, 140},
                                                                {94, 201, 98}, {253, 231, 37}}};
  const double f = std::clamp(std::isfinite(fraction) ? fraction : 0.0, 0.0, 1.0) * (kStops.size() - 1);
  const std::size_t i = std::min<std::size_t>(static_cast<std::size_t>(f), kStops.size() - 2);
  const double t = f - static_cast<double>(i);
  std::array<int, 3> c{};
  for (std::size_t k = 0; k < 3; ++k) c[k] = static_cast<int>(std::lround(kStops[i][k] * (1 - t) + kStops[i + 1][k] * t));
  return fmt::format("#{:02x}{:02x}{:02x}", c[0], c[1], c[2]);
}

double ColourScale::fraction(double value) const {
  if (log) {
    const double lo = std::log10(range.lo), hi = std::log10(range.hi);
    return hi > lo ? (std::log10(std::max(value, range.lo)) - lo) / (hi - lo) : 0.0;
  }
  return range.span() > 0.0 ? (value - range.lo) / range.span() : 0.0;
}

std::string ColourScale::colour(double value) const { return ramp_colour(fraction(value)); }

std::string heat_cell(const Axes& a, double x, double y, double dx, double dy, std::string_view fill) {
  const double x0 = a.px(x - dx / 2), x1 = a.px(x + dx / 2), y0 = a.py(y + dy / 2), y1 = a.py(y - dy / 2);
  return fmt::format("<rect class=\"cell\" x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"{}\"/>\n",
                     std::min(x0, x1), std::min(y0, y1), std::abs(x1 - x0), std::abs(y1 - y0), escape(fill));
}

std::string colour_bar(const Box& box, const ColourScale& scale, std::string_view unit) {
  std::string svg = fmt::format("<g class=\"colour-bar\" data-min=\"{:g}\" data-max=\"{:g}\">\n", scale.range.lo,
                                scale.range.hi);
  constexpr int kSteps = 48;
  for (int i = 0; i < kSteps; ++i) {
    const double f = (i + 0.5) / kSteps;
    svg += fmt::format("<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.2f}\" fill=\"{}\"/>", box.x,
                       box.y + box.h * (1.0 - static_cast<double>(i + 1) / kSteps), box.w, box.h / kSteps + 0.3,
                       ramp_colour(f));
  }
  svg += fmt::format("\n<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" fill=\"none\" stroke=\"#333\"/>\n",
                     box.x, box.y, box.w, box.h);
  const std::vector<double> ticks = scale.log ? log_ticks(scale.range) : nice_ticks(scale.range);
  const double step = ticks.size() > 1 ? ticks[1] - ticks[0] : 1.0;
  for (const double v : ticks) {
    const double y = box.y + box.h * (1.0 - scale.fraction(v));
    svg += fmt::format("<line x1=\"{:.1f}\" y1=\"{:.1f}\" x2=\"{:.1f}\" y2=\"{:.1f}\" stroke=\"#333\"/>", box.x + box.w,
                       y, box.x + box.w + 4, y);
    svg += text(box.x + box.w + 6, y + 3.5, scale.log ? fmt::format("{:g}", v) : tick_label(v, step),
                fmt::format("class=\"tick\" data-value=\"{:g}\"", v));
  }
  svg += text(box.x, box.y - 8, unit, "class=\"axis-label\"");
  return svg + "</g>\n";
}

}  // namespace magtrack::tools::svg
