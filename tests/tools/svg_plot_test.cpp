// tools/common/svg_plot: the shared SVG drawing of the tools (ticks, escaping, traces, legends, colours).
#include "svg_plot.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

namespace svg = magtrack::tools::svg;

namespace {

std::size_t count(const std::string& haystack, const std::string& needle) {
  std::size_t n = 0;
  for (std::size_t at = haystack.find(needle); at != std::string::npos; at = haystack.find(needle, at + 1)) ++n;
  return n;
}

bool is_one_two_five(double step) {
  const double mantissa = step / std::pow(10.0, std::floor(std::log10(step) + 1e-9));
  return std::abs(mantissa - 1) < 1e-9 || std::abs(mantissa - 2) < 1e-9 || std::abs(mantissa - 5) < 1e-9;
}

}  // namespace

TEST(SvgPlot, StepsAreOneTwoOrFiveTimesAPowerOfTen) {
  EXPECT_DOUBLE_EQ(svg::nice_step(10.0, 5), 2.0);
  EXPECT_DOUBLE_EQ(svg::nice_step(1.0, 5), 0.2);
  EXPECT_DOUBLE_EQ(svg::nice_step(0.03, 5), 0.005);
  EXPECT_DOUBLE_EQ(svg::nice_step(700.0, 5), 100.0);
  for (const double span : {1e-6, 0.0123, 0.9, 3.7, 42.0, 999.0, 12345.0, 7e9}) {
    const double step = svg::nice_step(span, 5);
    EXPECT_TRUE(is_one_two_five(step)) << span << " -> " << step;
    EXPECT_GE(span / step, 2.0) << span;
    EXPECT_LE(span / step, 12.5) << span;
  }
}

TEST(SvgPlot, NiceRangeEndsOnTicksAndCoversTheData) {
  const svg::Range r = svg::nice_range({-10.3, 9.7});
  EXPECT_DOUBLE_EQ(r.lo, -15.0);
  EXPECT_DOUBLE_EQ(r.hi, 10.0);
  const svg::Range exact = svg::nice_range({0.0, 2.5});
  EXPECT_DOUBLE_EQ(exact.lo, 0.0);
  EXPECT_DOUBLE_EQ(exact.hi, 2.5) << "a data end on a tick adds no step";
  const svg::Range flat = svg::nice_range({26.0, 26.0});
  EXPECT_LT(flat.lo, 26.0);
  EXPECT_GT(flat.hi, 26.0);
}

TEST(SvgPlot, TicksAreTheMultiplesOfTheStepInsideTheRange) {
  EXPECT_EQ(svg::nice_ticks({0.0, 10.0}), (std::vector<double>{0, 2, 4, 6, 8, 10}));
  const std::vector<double> t = svg::nice_ticks({-0.3, 0.3});
  ASSERT_EQ(t.size(), 7u);
  EXPECT_DOUBLE_EQ(t.front(), -0.3);
  EXPECT_EQ(t[3], 0.0);
  EXPECT_FALSE(std::signbit(t[3])) << "no -0 label";
  EXPECT_EQ(svg::tick_label(t[3], 0.1), "0");
  EXPECT_EQ(svg::tick_label(0.25, 0.05), "0.25");
  EXPECT_EQ(svg::tick_label(-10, 5), "-10");
  EXPECT_EQ(svg::tick_label(0.3, 0.1), "0.3");
}

TEST(SvgPlot, LogTicksAreDecadesOrOneTwoFive) {
  EXPECT_EQ(svg::log_ticks({0.001, 1.0}), (std::vector<double>{0.001, 0.01, 0.1, 1.0}));
  const std::vector<double> narrow = svg::log_ticks({0.03, 0.6});
  ASSERT_EQ(narrow.size(), 4u);
  EXPECT_DOUBLE_EQ(narrow[0], 0.05);
  EXPECT_DOUBLE_EQ(narrow[1], 0.1);
  EXPECT_DOUBLE_EQ(narrow[2], 0.2);
  EXPECT_DOUBLE_EQ(narrow[3], 0.5);
  EXPECT_TRUE(svg::log_ticks({0.0, 1.0}).empty()) << "a log axis needs a positive range";
}

TEST(SvgPlot, FiniteRangeSkipsNaNAndInfinity) {
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  const std::vector<double> v{nan, 3.0, -inf, -2.0, 7.5, inf};
  const auto r = svg::finite_range(v);
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->lo, -2.0);
  EXPECT_EQ(r->hi, 7.5);
  const std::vector<double> none{nan, inf};
  EXPECT_FALSE(svg::finite_range(none).has_value());
  EXPECT_FALSE(svg::merged(std::nullopt, std::nullopt).has_value());
  EXPECT_EQ(svg::merged(svg::Range{0, 1}, svg::Range{-3, 0.5})->lo, -3.0);
}

TEST(SvgPlot, EscapeMakesTextSafeForXml) {
  EXPECT_EQ(svg::escape("a<b & \"c\" 'd'>"), "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;");
  EXPECT_EQ(svg::escape(std::string("x\x01y\x1b")), "x?y?") << "control characters XML 1.0 forbids";
  EXPECT_EQ(svg::escape("tab\tnewline\n"), "tab\tnewline\n");
}

TEST(SvgPlot, AxesMapDataToTheBox) {
  const svg::Axes a{{100, 50, 200, 100}, {0, 10}, {-1, 1}, false};
  EXPECT_DOUBLE_EQ(a.px(0), 100);
  EXPECT_DOUBLE_EQ(a.px(10), 300);
  EXPECT_DOUBLE_EQ(a.py(-1), 150) << "y grows up the page";
  EXPECT_DOUBLE_EQ(a.py(1), 50);
  const svg::Axes log{{0, 0, 100, 100}, {0, 1}, {0.01, 1}, true};
  EXPECT_DOUBLE_EQ(log.py(0.1), 50);
}

TEST(SvgPlot, AxesCarryTicksLabelsAndAClip) {
  const svg::Axes a{{60, 40, 300, 200}, {0, 5}, {0, 30}, false};
  const std::string s = svg::begin_axes(a, {"Position", "time (s)", "position (mm)", {}, {}}, "clip-1") + svg::end_axes();
  EXPECT_EQ(count(s, "class=\"tick x-tick\""), 6u) << s;  // 0..5 by 1
  EXPECT_EQ(count(s, "class=\"tick y-tick\""), 7u) << s;  // 0..30 by 5
  EXPECT_NE(s.find(">time (s)</text>"), std::string::npos);
  EXPECT_NE(s.find(">position (mm)</text>"), std::string::npos);
  EXPECT_NE(s.find("<clipPath id=\"clip-1\">"), std::string::npos);
  EXPECT_EQ(count(s, "<g"), count(s, "</g>")) << "end_axes closes what begin_axes opened";
  svg::AxisLabels categories{"Status", "time (s)", "", {{1.0, "converged"}, {0.0, "lost"}}, {}};
  const std::string c = svg::begin_axes(a, categories, "clip-2") + svg::end_axes();
  EXPECT_EQ(count(c, "class=\"tick y-tick\""), 2u);
  EXPECT_NE(c.find(">converged</text>"), std::string::npos);
}

TEST(SvgPlot, TraceBreaksAtMissingValuesAndThinsLongSeries) {
  const svg::Axes a{{0, 0, 100, 100}, {0, 4}, {0, 4}, false};
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<double> x{0, 1, 2, 3, 4}, y{0, 1, nan, 3, 4};
  const std::string s = svg::trace(a, x, y, {"x <fit>", "#d62728", 1.3, ""});
  EXPECT_NE(s.find("data-label=\"x &lt;fit&gt;\""), std::string::npos) << s;
  EXPECT_EQ(count(s, "M"), 2u) << "NaN lifts the pen: two pieces " << s;
  EXPECT_EQ(count(s, " L"), 2u) << s;
  std::vector<double> many(100000), line(100000);
  for (std::size_t i = 0; i < many.size(); ++i) many[i] = line[i] = static_cast<double>(i) / 25000.0;
  const std::string thin = svg::trace(a, many, line, {"long", "#000", 1.0, ""}, 1000);
  EXPECT_LE(count(thin, " L") + 1, 1000u);
  EXPECT_GE(count(thin, " L") + 1, 500u);
}

TEST(SvgPlot, LegendHasOneLabelPerEntry) {
  const std::vector<svg::LegendEntry> e{{"m1 x", "#1f77b4", ""}, {"m2 x", "#d62728", "6,3"}};
  const std::string s = svg::legend(10, 20, e);
  EXPECT_EQ(count(s, "class=\"legend-label\""), 2u);
  EXPECT_NE(s.find(">m2 x</text>"), std::string::npos);
  EXPECT_NE(s.find("stroke-dasharray=\"6,3\""), std::string::npos);
  const std::vector<svg::LegendEntry> many(9, {"m1 x", "#000", ""});
  const std::string rows = svg::legend(10, 20, many, 200);
  EXPECT_NE(rows.find("y=\"34.0\""), std::string::npos) << "a second row " << rows;
  EXPECT_EQ(rows.find("y=\"62.0\""), std::string::npos) << "at most three rows " << rows;
}

TEST(SvgPlot, ColourScaleRunsFromDarkToBright) {
  EXPECT_EQ(svg::ramp_colour(0.0), "#440154");
  EXPECT_EQ(svg::ramp_colour(1.0), "#fde725");
  EXPECT_EQ(svg::ramp_colour(-3.0), svg::ramp_colour(0.0)) << "clamped";
  const svg::ColourScale log{{0.01, 1.0}, true};
  EXPECT_DOUBLE_EQ(log.fraction(0.1), 0.5);
  EXPECT_DOUBLE_EQ(log.fraction(0.001), 0.0);
  const std::string bar = svg::colour_bar({0, 0, 20, 200}, log, "sigma (mm)");
  EXPECT_EQ(count(bar, "class=\"tick\""), 3u) << "0.01, 0.1, 1";
  EXPECT_NE(bar.find(">sigma (mm)</text>"), std::string::npos);
}
