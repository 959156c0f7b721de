// magtrack-calibrate end to end: runs the built binary on EEPROM images and CSVs made with the synthetic
// sensor model, and checks the exit codes, the table, the calibration file (the very calibration the
// library computes), the SVG report, the quality gate, and every kind of bad input (exit 2, a message,
// never a crash).
#include <gtest/gtest.h>
#include <unistd.h>

#include <sys/wait.h>

#include <Eigen/Geometry>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <regex>
#include <string>
#include <vector>

#include <magtrack/sim_device.hpp>
#include "magtrack/cal_image.hpp"
#include "magtrack/calibration.hpp"
#include "magtrack/calibration_file.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/version.hpp"
#include "cli_run.hpp"

namespace magtrack {
namespace {

namespace fs = std::filesystem;

const std::string kTool = MAGTRACK_BINARY_DIR "/tools/magtrack-calibrate";

using ToolRun = magtrack::testing::CliRun;

std::string read_text(const fs::path& p) { return magtrack::testing::slurp_file(p); }

void write_bytes(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << bytes;
}

void write_bytes(const fs::path& p, const std::vector<std::uint8_t>& bytes) {
  write_bytes(p, std::string(bytes.begin(), bytes.end()));
}

fs::path scratch_dir() { return magtrack::testing::test_scratch_dir("magtrack_calibrate_test_"); }

// Runs the tool with `args` (shell syntax) in `dir`.
ToolRun run_tool(const fs::path& dir, const std::string& args) {
  return magtrack::testing::run_in(dir, "'" + kTool + "' " + args);
}

bool contains(const std::string& s, const std::string& needle) { return s.find(needle) != std::string::npos; }

constexpr double kB0Ut = 46.5188;  // |kDefaultEarthField| in uT, what --field-uT passes

// The paper's array with random sensor errors, turned to n random attitudes in the default earth field.
CalibrationSet record(std::size_t n, std::uint64_t seed) {
  const sim::SyntheticArray array = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), seed);
  CalibrationSet set = sim::attitude_calibration_set(array, n, seed + 100, 21.5);
  set.ids = {0, 1, 2, 3, 4, 5, 6, 7};
  return set;
}

CalibrationOptions tool_options() {
  CalibrationOptions o;
  o.field_magnitude_ut = kB0Ut;
  return o;
}

class CalibrateTool : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(fs::exists(kTool)) << kTool << " not built";
    dir = scratch_dir();
  }
  void TearDown() override { fs::remove_all(dir); }
  fs::path dir;
};

TEST_F(CalibrateTool, ImageToCalibrationFileAndReport) {
  ASSERT_NEAR(sim::kDefaultEarthField.norm() * 1e6, kB0Ut, 1e-4);
  const CalibrationSet set = record(1500, 1);
  write_bytes(dir / "cal.bin", make_calibration_image(set, 10));
  const ToolRun r = run_tool(dir, "cal.bin -o cal.json --field-uT 46.5188 --serial 0042ABC --report cal.svg");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_TRUE(contains(r.out, "EEPROM image, 72016 bytes, map 0xFF, 10 Sa/s, CRC 0x")) << r.out;
  EXPECT_TRUE(contains(r.out, "8 sensors (ids 0 1 2 3 4 5 6 7), 1500 readings, temperature 21.5 C, serial 0042ABC"))
      << r.out;
  EXPECT_TRUE(contains(r.out, "offset uT (x y z)") && contains(r.out, "gain (x y z)") &&
              contains(r.out, "nonorth deg") && contains(r.out, "euler deg") && contains(r.out, "rms(E) uT") &&
              contains(r.out, "cover"))
      << r.out;
  EXPECT_TRUE(contains(r.out, "verdict: accepted")) << r.out;
  EXPECT_TRUE(contains(r.out, "calibration: cal.json")) << r.out;
  EXPECT_TRUE(contains(read_text(dir / "cal.svg"), "B0 = 46.52 uT (given)"));

  // The file holds exactly the calibration the library computes from the same set, plus the metadata.
  const Calibration expected = calibrate(set, tool_options());
  const Calibration got = load_calibration(dir / "cal.json");
  ASSERT_EQ(got.size(), 8u);
  for (std::size_t k = 0; k < 8; ++k) {
    EXPECT_EQ(got.sensors[k].T, expected.sensors[k].T) << k;
    EXPECT_EQ(got.sensors[k].offset, expected.sensors[k].offset) << k;
    EXPECT_EQ(got.sensors[k].R, expected.sensors[k].R) << k;
  }
  EXPECT_TRUE(got.accepted);
  EXPECT_EQ(got.device_serial, "0042ABC");
  EXPECT_EQ(got.date.size(), 20u) << got.date;  // 2026-12-13T06:30:00Z
  EXPECT_EQ(got.library_version, library_version());
  EXPECT_DOUBLE_EQ(got.temperature_c, 21.5);
  EXPECT_DOUBLE_EQ(got.field_magnitude_ut, kB0Ut);
  EXPECT_TRUE(got.field_magnitude_given);
  EXPECT_EQ(got.readings, 1500u);
  EXPECT_TRUE(check_temperature(got, 27.0).recalibrate());

  const std::string svg = read_text(dir / "cal.svg");
  EXPECT_EQ(svg.rfind("<svg xmlns=\"http://www.w3.org/2000/svg\"", 0), 0u);
  EXPECT_EQ(svg.substr(svg.size() - 7), "</svg>\n");
  for (int k = 0; k < 8; ++k) EXPECT_TRUE(contains(svg, "sensor " + std::to_string(k) + " (id")) << k;
  EXPECT_TRUE(contains(svg, "Stage-1 residuals") && contains(svg, "Consistency sqrt(E_k)")) << "histogram and E_k chart";
  EXPECT_FALSE(contains(svg, "<script")) << "self-contained, static";
}

TEST_F(CalibrateTool, ProgressShowsTheRefinementStepsOnlyWhenAsked) {
  const CalibrationSet set = record(1500, 1);
  write_bytes(dir / "cal.bin", make_calibration_image(set, 10));
  const ToolRun plain = run_tool(dir, "cal.bin -o plain.json --field-uT 46.5188");
  ASSERT_EQ(plain.exit_code, 0) << plain.err;
  EXPECT_FALSE(contains(plain.err, "  calibrate [")) << "not a terminal and not asked: no progress\n" << plain.err;
  const ToolRun shown = run_tool(dir, "cal.bin -o shown.json --field-uT 46.5188 --progress");
  ASSERT_EQ(shown.exit_code, 0) << shown.err;
  EXPECT_EQ(shown.err.find('\r'), std::string::npos) << "not a terminal: whole lines";
  // 8 ellipsoids and 7 rotations; the last state is always drawn.
  EXPECT_TRUE(std::regex_search(shown.err, std::regex(R"(  calibrate \[#{40}\] 100 %  15 / 15 steps)"))) << shown.err;
  const Calibration a = load_calibration(dir / "plain.json"), b = load_calibration(dir / "shown.json");
  for (std::size_t k = 0; k < 8; ++k) EXPECT_EQ(a.sensors[k].T, b.sensors[k].T) << k;
  const ToolRun both = run_tool(dir, "cal.bin -o x.json --progress --no-progress");
  EXPECT_EQ(both.exit_code, 2) << both.err;
}

TEST_F(CalibrateTool, CsvGivesTheSameCalibrationAsTheImage) {
  CalibrationSet set = record(800, 2);
  set.lsb_per_ut = 6.6;
  write_bytes(dir / "cal.bin", make_calibration_image(set));
  write_bytes(dir / "cal.csv", to_calibration_csv(set));
  ASSERT_EQ(run_tool(dir, "cal.bin -o a.json").exit_code, 0);
  const ToolRun r = run_tool(dir, "cal.csv -o b.json --range 500 --temperature 21.5");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_TRUE(contains(r.out, "CSV, range +-500 uT")) << r.out;
  const Calibration a = load_calibration(dir / "a.json");
  const Calibration b = load_calibration(dir / "b.json");
  for (std::size_t k = 0; k < 8; ++k) EXPECT_EQ(a.sensors[k].T, b.sensors[k].T) << k;
  EXPECT_FALSE(a.field_magnitude_given) << "no --field-uT: arbitrary scale";
  EXPECT_DOUBLE_EQ(b.temperature_c, 21.5);
}

TEST_F(CalibrateTool, ArrayFileGivesIdsAndTheArrayFrame) {
  CalibrationSet set = record(800, 3);
  write_bytes(dir / "cal.csv", to_calibration_csv(set));
  SensorArray array = SensorArray::paper_3_plus_5();
  array.save(dir / "array.json");
  const ToolRun r = run_tool(dir, "cal.csv --array array.json -o cal.json");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  const Calibration c = load_calibration(dir / "cal.json");
  EXPECT_EQ(c.ids, (std::vector<int>{0, 1, 2, 3, 4, 5, 6, 7}));
  EXPECT_EQ(c.reference_orientation, array.sensors[0].orientation);
  // A CSV with ids the array does not have.
  CalibrationSet other = set;
  other.ids = {0, 1, 2, 3, 4, 5, 6, 42};
  write_bytes(dir / "other.csv", to_calibration_csv(other));
  const ToolRun bad = run_tool(dir, "other.csv --array array.json");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_TRUE(contains(bad.err, "has no sensor with id 42")) << bad.err;
}

TEST_F(CalibrateTool, QualityGateRejectsAStuckAxisAndWritesOnlyWithForce) {
  CalibrationSet set = record(800, 4);
  for (std::size_t n = 0; n < set.readings(); ++n) set.counts[24 * n + 3 * 5 + 1] = 123;  // sensor 5, y stuck
  write_bytes(dir / "cal.bin", make_calibration_image(set));
  const ToolRun r = run_tool(dir, "cal.bin -o cal.json --report cal.svg");
  EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
  EXPECT_TRUE(contains(r.out, "verdict: rejected")) << r.out;
  EXPECT_TRUE(contains(r.out, "sensor 5: ")) << r.out;
  EXPECT_TRUE(contains(r.out, "not written (rejected; --force writes it anyway)")) << r.out;
  EXPECT_FALSE(fs::exists(dir / "cal.json"));
  EXPECT_TRUE(fs::exists(dir / "cal.svg")) << "the report is written either way: it shows what is wrong";
  EXPECT_TRUE(contains(read_text(dir / "cal.svg"), "REJECTED"));
  // No --field-uT: the report gives no uT figure for B0 (it is the solve's unit, not a measurement).
  EXPECT_TRUE(contains(read_text(dir / "cal.svg"), "B0 of arbitrary scale (no --field-uT: gains relative)"));
  EXPECT_FALSE(contains(read_text(dir / "cal.svg"), "B0 = 1.00 uT"));

  const ToolRun forced = run_tool(dir, "cal.bin -o cal.json --force");
  EXPECT_EQ(forced.exit_code, 1);
  const Calibration c = load_calibration(dir / "cal.json");
  EXPECT_FALSE(c.accepted);
  EXPECT_FALSE(c.sensors[5].accepted);
  EXPECT_TRUE(c.sensors[4].accepted);
}

// Issue 17: the board turned through the upper hemisphere only. The precision gate rejects it (exit 1)
// and says what to do; --accept-imprecise accepts it with the warning; the report maps the coverage.
TEST_F(CalibrateTool, UpperHemisphereIsRejectedWithAdviceAndAcceptedOnlyWhenAsked) {
  const sim::SyntheticArray array = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 6);
  CalibrationSet set = sim::attitude_calibration_set(array, 2000, 106, array.temperature_c, sim::AttitudeCoverage::kUpperHemisphere);
  set.ids = {0, 1, 2, 3, 4, 5, 6, 7};
  write_bytes(dir / "half.bin", make_calibration_image(set));
  SensorArray::paper_3_plus_5().save(dir / "array.json");
  const ToolRun r = run_tool(dir, "half.bin --field-uT 46.5188 --array array.json -o cal.json --report half.svg");
  EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
  EXPECT_TRUE(contains(r.out, "poorly determined: sigma")) << r.out;
  EXPECT_TRUE(contains(r.out, "what to do:")) << r.out;
  EXPECT_TRUE(contains(r.out, "with the board's z axis pointing down: turn it upside down and rotate it")) << r.out;
  EXPECT_TRUE(contains(r.out, "precision (1 sigma):")) << r.out;
  EXPECT_FALSE(fs::exists(dir / "cal.json"));
  const std::string svg = read_text(dir / "half.svg");
  EXPECT_TRUE(contains(svg, "sensor 3: field directions")) << "a coverage map per sensor";
  EXPECT_TRUE(contains(svg, "to do: ")) << "the advice in the report";
  EXPECT_TRUE(contains(svg, "1-sigma: offset")) << "the sigmas in the report";

  const ToolRun lax = run_tool(dir, "half.bin --field-uT 46.5188 --array array.json -o cal.json --accept-imprecise");
  EXPECT_EQ(lax.exit_code, 0) << lax.out << lax.err;
  EXPECT_TRUE(contains(lax.out, "(accepted: the precision gate is off)")) << lax.out;
  const Calibration c = load_calibration(dir / "cal.json");
  EXPECT_TRUE(c.accepted);
  EXPECT_FALSE(c.guidance.empty());
  EXPECT_GT(c.sensors[2].sigma_offset_ut.maxCoeff(), 0.020) << "the imprecise figures are in the file";
}

// Issue 17: sets at two temperatures (an image's header, a CSV's comment line) -> a compensated file.
TEST_F(CalibrateTool, SeveralTemperaturesGiveACompensatedCalibration) {
  sim::SyntheticArray array = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 7);
  array.temperature_c = 15.0;
  CalibrationSet cold = sim::attitude_calibration_set(array, 1500, 201, 15.0);
  array.temperature_c = 35.0;
  CalibrationSet warm = sim::attitude_calibration_set(array, 1500, 202, 35.0);
  cold.ids = warm.ids = {0, 1, 2, 3, 4, 5, 6, 7};
  write_bytes(dir / "cold.bin", make_calibration_image(cold));
  write_bytes(dir / "warm.csv", to_calibration_csv(warm));  // "# temperature_c: 35" first
  const ToolRun r = run_tool(dir, "cold.bin warm.csv --field-uT 46.5188 -o cal.json");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_TRUE(contains(r.out, "temperature 15.0 C")) << r.out;
  EXPECT_TRUE(contains(r.out, "temperature 35.0 C")) << r.out;
  EXPECT_TRUE(contains(r.out, "temperature-compensated over 15.0 to 35.0 C (reference 25.0 C)")) << r.out;
  EXPECT_TRUE(contains(r.out, "temperature drift (+- 1 sigma):")) << r.out;
  const Calibration c = load_calibration(dir / "cal.json");
  EXPECT_TRUE(c.temperature_compensated);
  EXPECT_DOUBLE_EQ(c.temperature_min_c, 15.0);
  EXPECT_DOUBLE_EQ(c.temperature_max_c, 35.0);
  EXPECT_NEAR(c.sensors[4].gain_drift_per_c(1), sim::kGainTempco, 5 * c.sensors[4].sigma_gain_drift_per_c(1));
  EXPECT_FALSE(check_temperature(c, 39.0).recalibrate());

  // --temperature names one recording's temperature: refused with several.
  const ToolRun both = run_tool(dir, "cold.bin warm.csv --temperature 20 -o other.json");
  EXPECT_EQ(both.exit_code, 2);
  EXPECT_TRUE(contains(both.err, "--temperature applies to a single recording")) << both.err;
  // A CSV without a temperature among several: named.
  CalibrationSet unknown = warm;
  unknown.temperature_c = std::numeric_limits<double>::quiet_NaN();
  write_bytes(dir / "unknown.csv", to_calibration_csv(unknown));
  const ToolRun none = run_tool(dir, "cold.bin unknown.csv -o other.json");
  EXPECT_EQ(none.exit_code, 2);
  EXPECT_TRUE(contains(none.err, "calibration set 1: its temperature is unknown")) << none.err;
  EXPECT_FALSE(fs::exists(dir / "other.json"));
}

TEST_F(CalibrateTool, BadInputExitsTwoWithAMessage) {
  const CalibrationSet set = record(300, 5);
  const std::vector<std::uint8_t> good = make_calibration_image(set);
  struct Case {
    std::string name;
    std::string content;
    std::string args;
    std::string message;
  };
  std::vector<Case> cases;
  const auto bytes = [](const std::vector<std::uint8_t>& v) { return std::string(v.begin(), v.end()); };
  cases.push_back({"truncated.bin", bytes(good).substr(0, 5000), "", "truncated, or count beyond the image"});
  cases.push_back({"header.bin", bytes(good).substr(0, 9), "", "truncated: 9 bytes"});
  std::string magic = bytes(good);
  magic[3] = 'X';
  cases.push_back({"magic.bin", magic, "", "bad magic"});
  std::string crc = bytes(good);
  crc[3000] = static_cast<char>(crc[3000] ^ 0x20);
  cases.push_back({"crc.bin", crc, "", "bad CRC"});
  std::string beyond = bytes(good);
  beyond[10] = static_cast<char>(0x2D);  // count 301 instead of 300 (little endian 0x012C)
  cases.push_back({"beyond.bin", beyond, "", "count = 301 records of 8 sensors need"});
  std::string version = bytes(good);
  version[4] = 1;
  cases.push_back({"version.bin", version, "", "unknown version 1"});
  cases.push_back({"range.bin", bytes(good), "--range 200", "--range 200 disagrees with the image"});
  cases.push_back({"empty.csv", "", "--input-format csv", "no header line"});
  cases.push_back({"columns.csv", "s0x,s0y,s0z,s1x,s1y,s1z\n1,2,3,4,5,6\n1,2,3,4,5\n", "", "line 3: 5 values, expected 6"});
  cases.push_back({"header.csv", "x,y,z\n1,2,3\n", "", "line 1: column 1 is 'x', expected s<id>x"});
  cases.push_back({"number.csv", "s0x,s0y,s0z\n1,2,3\n4,five,6\n", "", "line 3, column 2 (s0y): 'five' is not an integer"});
  // Fewer readings than parameters (93 for 8 sensors).
  CalibrationSet few = set;
  few.counts.resize(24 * 60);
  cases.push_back({"few.csv", to_calibration_csv(few), "", "60 readings of 8 sensors, fewer than the 93 parameters"});
  // All readings identical.
  CalibrationSet same(8);
  for (int n = 0; n < 200; ++n) same.add(std::vector<std::int16_t>(set.counts.begin(), set.counts.begin() + 24));
  cases.push_back({"same.csv", to_calibration_csv(same), "", "all 200 readings are identical"});
  cases.push_back({"same.bin", bytes(make_calibration_image(same)), "", "all 200 readings are identical"});
  for (const Case& c : cases) {
    write_bytes(dir / c.name, c.content);
    const ToolRun r = run_tool(dir, c.name + " -o out.json " + c.args);
    EXPECT_EQ(r.exit_code, 2) << c.name << ": " << r.out << r.err;
    EXPECT_TRUE(contains(r.err, "magtrack-calibrate: error: ")) << c.name << ": " << r.err;
    EXPECT_TRUE(contains(r.err, c.message)) << c.name << ": " << r.err;
    EXPECT_FALSE(fs::exists(dir / "out.json")) << c.name;
  }
  const ToolRun missing = run_tool(dir, "no-such-file.bin");
  EXPECT_EQ(missing.exit_code, 2) << missing.err;
  EXPECT_TRUE(contains(missing.err, "cannot open")) << missing.err;
  const ToolRun usage = run_tool(dir, "--no-such-option");
  EXPECT_EQ(usage.exit_code, 2);
  const ToolRun none = run_tool(dir, "");
  EXPECT_EQ(none.exit_code, 2);
  EXPECT_TRUE(contains(none.err, "DUMP is required")) << none.err;
}

TEST_F(CalibrateTool, HelpAndVersion) {
  const ToolRun help = run_tool(dir, "--help");
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_TRUE(contains(help.out, "Exit codes: 0 accepted, 1 rejected by a quality gate, 2 usage error")) << help.out;
  EXPECT_TRUE(contains(help.out, "--report") && contains(help.out, "--force") && contains(help.out, "--field-uT"));
  const ToolRun version = run_tool(dir, "--version");
  EXPECT_EQ(version.exit_code, 0);
  EXPECT_EQ(version.out, std::string("magtrack-calibrate ") + library_version() + "\n");
}

}  // namespace
}  // namespace magtrack
