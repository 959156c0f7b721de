// RowWriter's hand-written number printing against slow references, byte for byte: the exponent form
// against fmt's exactly rounded "{:.6e}", the fixed forms against the rule the CSV has always used (the
// integer nearest |x| 10^d, halves away from zero, then fmt beyond 9e15) and against fmt's exact
// rounding wherever the two rules cannot differ; whole CSV and JSON Lines rows of the pose columns
// against rows put together column by column with fmt.
#include <gtest/gtest.h>

#include <fmt/format.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include <magtrack/pose_output.hpp>

namespace {

using namespace magtrack;

// The fixed rule, written the slow way (what pose_output.cpp printed before its digits were hand-made).
std::string reference_fixed(double x, int decimals) {
  const double scaled = x * std::pow(10.0, decimals);
  if (!(std::abs(scaled) < 9.0e15)) return fmt::format("{:.{}f}", x, decimals);
  const auto v = static_cast<std::uint64_t>(std::llround(std::abs(scaled)));
  std::string s = std::signbit(x) ? "-" : "";
  std::uint64_t div = 1;
  for (int i = 0; i < decimals; ++i) div *= 10;
  s += std::to_string(v / div);
  if (decimals > 0) s += fmt::format(".{:0{}}", v % div, decimals);
  return s;
}

std::string reference_number(double x, const std::string& spec, bool csv) {
  if (!std::isfinite(x)) return csv ? "nan" : "null";
  if (spec == ".6e") return fmt::format("{:.6e}", x);
  const int decimals = spec[1] - '0';
  return reference_fixed(x, decimals);
}

// One row through RowWriter::format_row.
std::string formatted(RowWriter& w, const std::vector<double>& values, const std::vector<std::string_view>& texts) {
  return std::string(w.format_row(values, texts));
}

// Numbers of every magnitude a row can hold, both signs, and the awkward ones: zero, halves at each
// column's last digit, powers of ten and their neighbours, integers, the extremes.
std::vector<double> test_numbers() {
  std::vector<double> xs{0.0,    -0.0,   0.5,     -0.5,    1.5,      2.5,       0.05,    0.005,      0.0005,
                         1e-5,   5e-7,   9.5,     99.5,    999999.5, 9999999.5, 1e15,    9e15,       9.1e15,
                         1e16,   1e300,  -1e300,  1e-300,  5e-324,   1.7976931348623157e308, 123456.78949999,
                         0.1,    0.2,    0.3,     1.0 / 3, 2.0 / 3,  1e-15,     1e28,    1.0000005e-3};
  for (int e = -20; e <= 30; ++e) {
    const double p = std::pow(10.0, e);
    for (const double m : {1.0, 9.9999995, 9.999999, 1.2345675, 5.0000005})
      for (const double d : {-1.0, 0.0, 1.0}) xs.push_back(std::nextafter(m * p, d > 0 ? 1e308 : (d < 0 ? 0.0 : m * p)));
  }
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> exponent(-18.0, 20.0), unit(0.0, 1.0);
  for (int i = 0; i < 200000; ++i) {
    const double x = std::pow(10.0, exponent(rng)) * (unit(rng) < 0.5 ? -1.0 : 1.0);
    xs.push_back(x);
  }
  // Typical pose numbers: positions in mm, moments in A m^2, fields in uT, at the printed precisions.
  std::uniform_real_distribution<double> mm(-80.0, 80.0), moment(-0.2, 0.2);
  for (int i = 0; i < 50000; ++i) {
    xs.push_back(mm(rng));
    xs.push_back(moment(rng));
    xs.push_back(std::round(mm(rng) * 1e4) / 1e4 + 0.00005);  // a half at the 4th decimal
  }
  return xs;
}

TEST(RowWriterNumbers, ExponentFormIsFmtsExactlyRounded) {
  RowWriter w(nullptr, OutputFormat::kCsv, {{"m", ".6e"}});
  std::size_t differ = 0;
  for (const double x : test_numbers()) {
    const std::string got = formatted(w, {x}, {});
    const std::string want = reference_number(x, ".6e", true) + "\n";
    if (got != want && ++differ < 10) ADD_FAILURE() << fmt::format("{:.17g}: got {} want {}", x, got, want);
  }
  EXPECT_EQ(differ, 0u);
}

TEST(RowWriterNumbers, FixedFormsFollowTheirRuleAndFmtAwayFromHalves) {
  for (const char* spec : {".0f", ".1f", ".3f", ".4f", ".5f", ".6f"}) {
    RowWriter w(nullptr, OutputFormat::kCsv, {{"v", spec}});
    const int decimals = spec[1] - '0';
    std::size_t differ = 0, checked_against_fmt = 0;
    for (const double x : test_numbers()) {
      const std::string got = formatted(w, {x}, {});
      const std::string rule = reference_fixed(x, decimals) + "\n";
      if (got != rule && ++differ < 10) ADD_FAILURE() << fmt::format("{} {:.17g}: got {} want {}", spec, x, got, rule);
      // Where |x| 10^d is not within a rounding error of a half, the rule is fmt's exact rounding (below
      // 1e8 the product's rounding error is under 1e-8).
      const double scaled = std::abs(x) * std::pow(10.0, decimals);
      if (scaled < 1e8 && std::abs(scaled - std::floor(scaled) - 0.5) > 1e-6) {
        ++checked_against_fmt;
        EXPECT_EQ(got, fmt::format("{:.{}f}\n", x, decimals)) << spec << " " << fmt::format("{:.17g}", x);
      }
    }
    EXPECT_EQ(differ, 0u) << spec;
    EXPECT_GT(checked_against_fmt, 50000u) << spec;
  }
}

// Whole rows of the pose columns (with timing and truth), CSV and JSON Lines, against the same rows
// put together column by column; non-finite values, a text column and a short value list included.
TEST(RowWriterRows, PoseRowsAreByteIdenticalToAColumnByColumnReference) {
  const std::vector<Column> columns = pose_columns(/*no_timing=*/false, /*truth=*/true);
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> value(-100.0, 100.0), unit(0.0, 1.0);
  for (const OutputFormat format : {OutputFormat::kCsv, OutputFormat::kJsonl}) {
    const bool csv = format == OutputFormat::kCsv;
    RowWriter w(nullptr, format, columns);
    for (int row = 0; row < 2000; ++row) {
      std::vector<double> values;
      for (std::size_t i = 0; i + 1 < columns.size(); ++i) {
        const double u = unit(rng);
        values.push_back(u < 0.05 ? std::nan("") : (u < 0.07 ? std::numeric_limits<double>::infinity()
                                                              : value(rng) * std::pow(10.0, static_cast<int>(u * 12) - 6)));
      }
      if (row % 10 == 0) values.resize(values.size() - 3);  // missing trailing values print as nan / null
      const std::string_view status = row % 3 == 0 ? "converged" : "magnet_absent";
      std::string want = csv ? "" : "{";
      std::size_t v = 0;
      for (std::size_t i = 0; i < columns.size(); ++i) {
        if (i != 0) want += ',';
        if (!csv) want += "\"" + columns[i].name + "\":";
        if (columns[i].spec.empty()) {
          want += csv ? std::string(status) : "\"" + std::string(status) + "\"";
          continue;
        }
        const double x = v < values.size() ? values[v] : std::nan("");
        ++v;
        want += reference_number(x, columns[i].spec, csv);
      }
      want += csv ? "\n" : "}\n";
      ASSERT_EQ(formatted(w, values, {status}), want) << "row " << row;
    }
  }
}

// The buffered path (write, flush) gives the same bytes as format_row, header first.
TEST(RowWriterRows, WrittenRowsEqualFormattedRows) {
  std::FILE* f = std::tmpfile();
  ASSERT_NE(f, nullptr);
  const std::vector<Column> columns = pose_columns(true, false);
  RowWriter w(f, OutputFormat::kCsv, columns);
  RowWriter ref(nullptr, OutputFormat::kCsv, columns);
  std::string want;
  for (std::size_t i = 0; i < columns.size(); ++i) want += (i ? "," : "") + columns[i].name;
  want += "\n";
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> value(-1.0, 1.0);
  for (int row = 0; row < 20000; ++row) {  // several 64 KiB blocks
    std::vector<double> values(columns.size() - 1);
    for (double& x : values) x = value(rng) * 1e3;
    w.write(values, "converged");
    want += std::string(ref.format_row(values, std::vector<std::string_view>{"converged"}));
  }
  w.flush();
  std::rewind(f);
  std::string got;
  char buf[65536];
  for (std::size_t n; (n = std::fread(buf, 1, sizeof buf, f)) > 0;) got.append(buf, n);
  std::fclose(f);
  EXPECT_EQ(got.size(), want.size());
  EXPECT_TRUE(got == want);
}

}  // namespace

// JSON keys are copied as a fixed 32-byte block when short: names whose keys ("name":) are 31, 32 and
// 33 bytes, and a long one, print exactly, in every position, with integers of every digit count.
TEST(RowWriterRows, JsonKeysOfEveryLengthAroundTheBlockCopy) {
  std::vector<Column> columns;
  for (const std::size_t n : {std::size_t{28}, std::size_t{29}, std::size_t{30}, std::size_t{1}, std::size_t{80}})
    columns.push_back({std::string(n, static_cast<char>('a' + columns.size())), ".0f"});
  RowWriter w(nullptr, OutputFormat::kJsonl, columns);
  double x = 0.0;
  for (int digits = 1; digits <= 15; ++digits, x = x * 10.0 + 9.0) {
    std::string want = "{";
    for (std::size_t i = 0; i < columns.size(); ++i)
      want += (i != 0 ? ",\"" : "\"") + columns[i].name + "\":" + fmt::format("{:.0f}", x);
    want += "}\n";
    const std::vector<double> values(columns.size(), x);
    ASSERT_EQ(std::string(w.format_row(values, std::span<const std::string_view>{})), want) << digits << " digits";
  }
}
