// Progress lines of magtrack-cli (tools/common/progress_line.hpp) run by the shell with stderr captured
// in a file, i.e. not a terminal: without --progress nothing of it appears (captured output unchanged);
// with --progress the lines appear, one per update, never a carriage return, and the last one is the
// finished state; the rows written are the same either way. Also record --scene with several magnets:
// the recording tracks as the simulation does.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "cli_run.hpp"
#include "process.hpp"

namespace {

namespace fs = std::filesystem;
using magtrack::testing::CliRun;
using magtrack::testing::run_in;
using magtrack::testing::slurp_file;

const std::string kCli = std::string("'") + MAGTRACK_BINARY_DIR + "/tools/magtrack-cli'";

class CliProgress : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = magtrack::testing::test_scratch_dir("magtrack_cli_progress_"); }
  void TearDown() override { fs::remove_all(dir_); }
  CliRun cli(const std::string& args) const { return run_in(dir_, kCli + " " + args); }
  fs::path dir_;
};

// The lines of `text` that start with "  <label> " (progress lines).
std::vector<std::string> progress_lines(const std::string& text, const std::string& label) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);)
    if (line.rfind("  " + label + " ", 0) == 0) lines.push_back(line);
  return lines;
}

TEST_F(CliProgress, RecordShowsFramesOfTotalOnlyWhenAsked) {
  const CliRun plain = cli("record --simulate --frames 3000 -o plain.mtrec");
  ASSERT_EQ(plain.exit_code, 0) << plain.err;
  EXPECT_TRUE(progress_lines(plain.err, "record").empty()) << plain.err;
  EXPECT_EQ(plain.err.find('\r'), std::string::npos);

  const CliRun shown = cli("record --simulate --frames 3000 --progress -o shown.mtrec");
  ASSERT_EQ(shown.exit_code, 0) << shown.err;
  EXPECT_EQ(shown.err.find('\r'), std::string::npos) << "not a terminal: whole lines, no carriage return";
  const std::vector<std::string> lines = progress_lines(shown.err, "record");
  ASSERT_FALSE(lines.empty()) << shown.err;
  EXPECT_TRUE(std::regex_search(lines.back(), std::regex(R"(\[#{40}\] 100 %  3000 / 3000 frames  [0-9.]+ s$)")))
      << lines.back();
  // The progress comes before the summary, which is unchanged.
  EXPECT_LT(shown.err.find(lines.back()), shown.err.find("magtrack-cli record --simulate"));
  EXPECT_EQ(slurp_file(dir_ / "plain.mtrec").size(), slurp_file(dir_ / "shown.mtrec").size());

  const CliRun quiet = cli("record --simulate --frames 300 -q --force -o plain.mtrec");
  EXPECT_EQ(quiet.exit_code, 0);
  EXPECT_EQ(quiet.err, "");
  const CliRun both = cli("record --simulate --frames 30 --progress --no-progress -o x.mtrec");
  EXPECT_EQ(both.exit_code, 2) << both.err;
  EXPECT_NE(both.err.find("excludes"), std::string::npos) << both.err;
}

TEST_F(CliProgress, RecordByDurationShowsTheTime) {
  const CliRun r = cli("record --simulate --realtime --duration 0.3 --progress -q -o d.mtrec");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<std::string> lines = progress_lines(r.err, "record");
  ASSERT_FALSE(lines.empty()) << r.err;
  EXPECT_TRUE(std::regex_search(lines.back(), std::regex(R"(100 %  0\.3 s / 0\.3 s  )"))) << lines.back();
}

TEST_F(CliProgress, TrackOfAFileShowsBytesReadOfItsSize) {
  ASSERT_EQ(cli("record --simulate --frames 2000 -q -o sim.mtrec").exit_code, 0);
  const auto size = fs::file_size(dir_ / "sim.mtrec");
  const CliRun plain = cli("track rec:sim.mtrec --no-timing -o plain.csv");
  ASSERT_EQ(plain.exit_code, 0) << plain.err;
  EXPECT_TRUE(progress_lines(plain.err, "track").empty()) << plain.err;
  const CliRun shown = cli("track rec:sim.mtrec --no-timing --progress -o shown.csv");
  ASSERT_EQ(shown.exit_code, 0) << shown.err;
  const std::vector<std::string> lines = progress_lines(shown.err, "track");
  ASSERT_FALSE(lines.empty()) << shown.err;
  // The whole file read: 100 % of its size (kB above 10^4 bytes).
  const std::string total = std::to_string((size + 500) / 1000) + " kB";
  EXPECT_NE(lines.back().find("100 %  " + total + " / " + total), std::string::npos) << lines.back() << " size " << size;
  EXPECT_EQ(shown.err.find('\r'), std::string::npos);
  EXPECT_EQ(slurp_file(dir_ / "plain.csv"), slurp_file(dir_ / "shown.csv"));
  // Not a file: no progress (the simulation has no size), whatever is asked.
  const CliRun sim = cli("track --simulate --frames 50 --progress --no-timing -o sim.csv");
  ASSERT_EQ(sim.exit_code, 0) << sim.err;
  EXPECT_TRUE(progress_lines(sim.err, "track").empty()) << sim.err;
}

// record --scene two-magnets: the scene's own array and exact calibration go into the recording, so
// tracking it gives the simulation's rows (the recording starts at a frame, time_s from --rate).
TEST_F(CliProgress, SeveralMagnetScenesRecordAndTrackAsSimulated) {
  for (const std::string scene : {"two-magnets", "three-magnets"}) {
    const std::string n = scene == "two-magnets" ? "2" : "3";
    ASSERT_EQ(cli("record --simulate --scene " + scene + " --frames 120 --seed 2 -q --force -o m.mtrec").exit_code, 0);
    const CliRun rec = cli("track rec:m.mtrec --magnets " + n + " --rate 100 --no-timing -q");
    const CliRun sim = cli("track --simulate --scene " + scene + " --magnets " + n + " --frames 120 --seed 2 --no-timing -q");
    ASSERT_EQ(rec.exit_code, 0) << rec.err;
    ASSERT_EQ(sim.exit_code, 0) << sim.err;
    EXPECT_EQ(std::count(rec.out.begin(), rec.out.end(), '\n'), 121) << scene;
    EXPECT_TRUE(rec.out == sim.out) << scene;
  }
}

}  // namespace
