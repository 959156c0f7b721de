// magtrack-cli end to end: runs the built binary and checks exit codes, determinism, the documented
// columns and the tracking accuracy against the simulator's truth and the Cramer-Rao bound.
#include <gtest/gtest.h>
#include <unistd.h>
#include <nlohmann/json.hpp>
#include <fmt/format.h>

#include <sys/wait.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "magtrack/dipole_fit.hpp"
#include "magtrack/frame_decoder.hpp"
#include "magtrack/precision.hpp"
#include "magtrack/recording.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/version.hpp"
#include "cli_run.hpp"
#include "csv_table.hpp"

namespace {

namespace fs = std::filesystem;

const std::string kCli = MAGTRACK_BINARY_DIR "/tools/magtrack-cli";

using magtrack::testing::CliRun;

std::string read_file(const fs::path& p) { return magtrack::testing::slurp_file(p); }

// The test's folder; every run of one test shares it (a test writes a file, then reads it with the CLI).
fs::path scratch_dir() { return magtrack::testing::test_scratch("magtrack_cli_test_"); }

// Runs magtrack-cli with `args` (shell syntax) in the test's folder, its stdin a pipe from `producer`
// (a shell command run there) when one is given; captures stdout and stderr.
CliRun run_cli_piped(const std::string& producer, const std::string& args) {
  return magtrack::testing::run_piped_in(scratch_dir(), producer, "'" + kCli + "' " + args);
}

CliRun run_cli(const std::string& args) { return run_cli_piped("", args); }

using Csv = magtrack::testing::CsvTable;
using magtrack::testing::parse_csv;
using magtrack::testing::split_fields;

const std::vector<std::string> kPoseColumns{
    "time_s", "seq",    "x_mm",   "y_mm",   "z_mm",        "mx",       "my",    "mz",    "m_abs",  "theta_deg",
    "phi_deg", "b0x_uT", "b0y_uT", "b0z_uT", "residual_uT", "chi2_dof", "sx_mm", "sy_mm", "sz_mm",  "status",
    "missing", "rejected"};
const std::vector<std::string> kTruthColumns{"true_x_mm",   "true_y_mm",   "true_z_mm",   "true_mx",
                                             "true_my",     "true_mz",     "true_b0x_uT", "true_b0y_uT",
                                             "true_b0z_uT", "err_mm",      "crb_mm"};

// Every test: the binary must have been built (ninja magtrack-cli); with MAGTRACK_BUILD_TOOLS=OFF there is none.
class Cli : public ::testing::Test {
 protected:
  // The test target depends on magtrack-cli (tests/CMakeLists.txt), so a missing binary is a failure.
  void SetUp() override { ASSERT_TRUE(fs::exists(kCli)) << kCli << " does not exist: build the magtrack-cli target"; }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(scratch_dir(), ec);
  }
};

TEST_F(Cli, VersionPrintsTheLibraryVersion) {
  const CliRun r = run_cli("--version");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find(std::string("magtrack-cli ") + MAGTRACK_VERSION_STRING), std::string::npos) << r.out;
}

TEST_F(Cli, HelpOnEverySubcommand) {
  for (const char* args : {"--help", "track --help", "demo --help", "plan --help", "record --help", "replay --help",
                           "stream --help"}) {
    const CliRun r = run_cli(args);
    EXPECT_EQ(r.exit_code, 0) << args << ": " << r.err;
    EXPECT_NE(r.out.find("Usage:"), std::string::npos) << args;
  }
  EXPECT_NE(run_cli("track --help").out.find("--simulate"), std::string::npos);
  // demo takes no source: its help speaks of the simulation only.
  const std::string demo = run_cli("demo --help").out;
  for (const char* word : {"source", "recording", "raw bytes"}) EXPECT_EQ(demo.find(word), std::string::npos) << word << ":\n" << demo;
}

// The timing line splits the wall time: a paced run (--realtime) waits for its frames, and that wait
// is neither fitting nor "the rest"; an unpaced one waits for nothing. (The figures are read, not bounded.)
TEST_F(Cli, TheTimingLineLeavesTheWaitForAPacedSourceOut) {
  const CliRun paced = run_cli("track --simulate --realtime --frames 20 --no-timing -o /dev/null");
  ASSERT_EQ(paced.exit_code, 0) << paced.err;
  std::smatch m;
  const std::regex line(R"(([0-9.]+) s wall, [0-9]+ frames/s; ([0-9.]+) s waiting for the source, ([0-9.]+) s working \()");
  ASSERT_TRUE(std::regex_search(paced.err, m, line)) << paced.err;
  const double wall = std::stod(m[1]), wait = std::stod(m[2]), work = std::stod(m[3]);
  EXPECT_GT(wait, 0.0);
  // Each figure is rounded to 0.01 s (+-0.005), so the identity holds within three half-units.
  EXPECT_NEAR(wait + work, wall, 0.0151) << "wait + work = wall\n" << paced.err;
  const CliRun unpaced = run_cli("track --simulate --frames 20 --no-timing -o /dev/null");
  ASSERT_EQ(unpaced.exit_code, 0) << unpaced.err;
  EXPECT_NE(unpaced.err.find("s wall"), std::string::npos) << unpaced.err;
  EXPECT_EQ(unpaced.err.find("waiting for the source"), std::string::npos) << unpaced.err;
}

TEST_F(Cli, SameArgumentsGiveIdenticalOutput) {
  const std::string args = "track --simulate --frames 400 --scene circle --no-timing --quiet";
  const CliRun a = run_cli(args);
  const CliRun b = run_cli(args);
  ASSERT_EQ(a.exit_code, 0) << a.err;
  ASSERT_EQ(b.exit_code, 0) << b.err;
  EXPECT_GT(a.out.size(), 1000u);
  EXPECT_EQ(a.out, b.out);
  EXPECT_TRUE(a.err.empty()) << "--quiet writes nothing to stderr: " << a.err;
  // Another seed is another run.
  const CliRun c = run_cli("track --simulate --frames 400 --scene circle --no-timing --quiet --seed 2");
  ASSERT_EQ(c.exit_code, 0) << c.err;
  EXPECT_NE(a.out, c.out);
}

TEST_F(Cli, CsvHasTheDocumentedColumnsAndTracksWithinTheCramerRaoBound) {
  const CliRun r = run_cli("track --simulate --frames 400 --scene circle --no-timing --truth");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Csv csv = parse_csv(r.out);
  std::vector<std::string> expected = kPoseColumns;
  expected.insert(expected.end(), kTruthColumns.begin(), kTruthColumns.end());
  ASSERT_EQ(csv.header, expected);
  ASSERT_EQ(csv.rows.size(), 400u);

  // The truth columns are the simulator's scene (computed here independently).
  const magtrack::sim::Scene scene = magtrack::sim::Scene::paper_circle();
  double sq = 0.0, crb = 0.0;
  for (std::size_t i = 0; i < csv.rows.size(); ++i) {
    ASSERT_EQ(csv.rows[i].size(), expected.size()) << "row " << i;
    EXPECT_EQ(csv.rows[i][csv.col("status")], "converged") << "row " << i;
    EXPECT_EQ(csv.num(i, "seq"), static_cast<double>(i));
    const double t = csv.num(i, "time_s");
    EXPECT_NEAR(t, static_cast<double>(i) / 100.0, 1e-9);
    const magtrack::sim::SceneState truth = scene.at(t);
    const Eigen::Vector3d p = truth.dipoles[0].position * 1e3;
    EXPECT_NEAR(csv.num(i, "true_x_mm"), p.x(), 1e-3);
    EXPECT_NEAR(csv.num(i, "true_y_mm"), p.y(), 1e-3);
    EXPECT_NEAR(csv.num(i, "true_z_mm"), p.z(), 1e-3);
    const Eigen::Vector3d fit(csv.num(i, "x_mm"), csv.num(i, "y_mm"), csv.num(i, "z_mm"));
    const double e2 = (fit - p).squaredNorm();
    EXPECT_NEAR(std::sqrt(e2), csv.num(i, "err_mm"), 2e-4);
    sq += e2;
    crb += csv.num(i, "crb_mm");
    EXPECT_NEAR(csv.num(i, "m_abs"), magtrack::sim::default_magnet_moment(), 0.05 * magtrack::sim::default_magnet_moment());
    EXPECT_LT(csv.num(i, "chi2_dof"), 10.0);
  }
  const double rms = std::sqrt(sq / static_cast<double>(csv.rows.size()));
  const double mean_crb = crb / static_cast<double>(csv.rows.size());
  EXPECT_GT(mean_crb, 0.0);
  EXPECT_LT(rms, 3.0 * mean_crb) << "RMS " << rms << " mm, mean CRB " << mean_crb << " mm";
  // The summary on stderr reports the same run.
  EXPECT_NE(r.err.find("400 frames decoded, 0 rejected"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("400 converged"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("Cramer-Rao"), std::string::npos) << r.err;
}

TEST_F(Cli, EverySceneTracks) {
  for (const char* scene : {"circle", "static", "zsweep", "rotating", "fast-circle"}) {
    const CliRun r = run_cli(std::string("track --simulate --frames 300 --quiet --no-timing --truth --scene ") + scene);
    ASSERT_EQ(r.exit_code, 0) << scene << ": " << r.err;
    const Csv csv = parse_csv(r.out);
    ASSERT_EQ(csv.rows.size(), 300u) << scene;
    double sq = 0.0, crb = 0.0;
    for (std::size_t i = 0; i < csv.rows.size(); ++i) {
      EXPECT_EQ(csv.rows[i][csv.col("status")], "converged") << scene << " row " << i;
      sq += std::pow(csv.num(i, "err_mm"), 2);
      crb += csv.num(i, "crb_mm");
    }
    const double n = static_cast<double>(csv.rows.size());
    EXPECT_LT(std::sqrt(sq / n), 3.0 * crb / n) << scene;
  }
}

// --filter and --smooth: every frame gets its row, in order; the filter's columns are there; the
// smoothed pose (10 frames late, the last 10 at the end) is nearer the truth than the fits on the fast
// circle; the pose columns carry the estimate, fit_*_mm the fit.
TEST_F(Cli, MotionFilterAndSmootherRows) {
  const std::string base = "track --simulate --scene fast-circle --frames 400 --quiet --no-timing --truth ";
  const CliRun plain = run_cli(base);
  const CliRun smooth = run_cli(base + "--filter ca --smooth=10");
  ASSERT_EQ(plain.exit_code, 0) << plain.err;
  ASSERT_EQ(smooth.exit_code, 0) << smooth.err;
  const Csv p = parse_csv(plain.out), s = parse_csv(smooth.out);
  ASSERT_EQ(p.rows.size(), 400u);
  ASSERT_EQ(s.rows.size(), 400u);
  double fit2 = 0.0, smooth2 = 0.0;
  for (std::size_t i = 0; i < s.rows.size(); ++i) {
    EXPECT_EQ(s.num(i, "seq"), static_cast<double>(i));
    // The same fits, from another warm start: equal to the print's 1e-4 mm and the fit's convergence.
    EXPECT_NEAR(s.num(i, "fit_x_mm"), p.num(i, "x_mm"), 2e-4) << "row " << i;
    EXPECT_TRUE(std::isfinite(s.num(i, "vx_mm_s"))) << "row " << i;
    const double dx = s.num(i, "x_mm") - s.num(i, "true_x_mm"), dy = s.num(i, "y_mm") - s.num(i, "true_y_mm"),
                 dz = s.num(i, "z_mm") - s.num(i, "true_z_mm");
    // From the printed columns (4 decimals each): within sqrt(3) * 1e-4 mm.
    EXPECT_NEAR(s.num(i, "filter_err_mm"), std::sqrt(dx * dx + dy * dy + dz * dz), 2e-4) << "row " << i;
    smooth2 += std::pow(s.num(i, "filter_err_mm"), 2);
    fit2 += std::pow(s.num(i, "err_mm"), 2);
  }
  EXPECT_LT(smooth2, 0.8 * fit2);
  // The speed of the circle, 2 pi 10 mm * 2 / s = 126 mm/s.
  const double vx = s.num(200, "vx_mm_s"), vy = s.num(200, "vy_mm_s");
  EXPECT_NEAR(std::hypot(vx, vy), 125.7, 5.0);
}

TEST_F(Cli, MagnetModelsAndTheirErrors) {
  const CliRun disc = run_cli("track --simulate --frames 50 --quiet --no-timing --truth --magnet cylinder:2,0.5");
  ASSERT_EQ(disc.exit_code, 0) << disc.err;
  EXPECT_EQ(parse_csv(disc.out).rows.size(), 50u);
  const CliRun sphere = run_cli("track --simulate --frames 20 --magnet sphere:2 -o sphere.csv");
  ASSERT_EQ(sphere.exit_code, 0) << sphere.err;
  for (const char* bad : {"--magnet cylinder:2", "--magnet cube", "--sim-magnet cylinder:0,1", "--filter kalman",
                          "--smooth=-3"}) {
    const CliRun r = run_cli(std::string("track --simulate --frames 5 --quiet ") + bad);
    EXPECT_EQ(r.exit_code, 2) << bad << ": " << r.err;
    EXPECT_FALSE(r.err.empty()) << bad;  // the parser or the tool says what is wrong
  }
  const CliRun no_sim = run_cli("track rec:missing.mtrec --sim-magnet sphere");
  EXPECT_EQ(no_sim.exit_code, 2);
  EXPECT_NE(no_sim.err.find("--sim-magnet needs --simulate"), std::string::npos) << no_sim.err;
}

TEST_F(Cli, SummaryNamesTheOutputFile) {
  const CliRun r = run_cli("track --simulate --frames 5 -o poses.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("5 rows -> poses.csv"), std::string::npos) << r.err;
}

TEST_F(Cli, JsonLinesCarryTheSameColumns) {
  const CliRun r = run_cli("track --simulate --frames 20 --format jsonl --quiet -o poses.jsonl");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(r.out.empty());
  std::ifstream in(scratch_dir() / "poses.jsonl");
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    const nlohmann::json j = nlohmann::json::parse(line);
    std::vector<std::string> expected = kPoseColumns;
    expected.push_back("fit_us");
    ASSERT_EQ(j.size(), expected.size()) << line;
    for (const std::string& c : expected) EXPECT_TRUE(j.contains(c)) << c;
    EXPECT_EQ(j["status"], "converged");
    EXPECT_EQ(j["seq"].get<int>(), n);
    EXPECT_GE(j["fit_us"].get<double>(), 0.0);
    ++n;
  }
  EXPECT_EQ(n, 20);
}

TEST_F(Cli, CorruptedBytesAreRejectedByTheDecoderAndTrackingGoesOn) {
  const CliRun r = run_cli("track --simulate --frames 1000 --corrupt 0.05 --no-timing");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Csv csv = parse_csv(r.out);
  EXPECT_LT(csv.rows.size(), 1000u);
  EXPECT_GT(csv.rows.size(), 900u);
  for (std::size_t i = 0; i < csv.rows.size(); ++i) EXPECT_EQ(csv.rows[i][csv.col("status")], "converged");
  EXPECT_EQ(r.err.find(" 0 rejected"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find(std::to_string(csv.rows.size()) + " frames decoded"), std::string::npos) << r.err;
}

TEST_F(Cli, DemoWritesItsCsvToTheCurrentDirectory) {
  const CliRun r = run_cli("demo");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Csv csv = parse_csv(read_file(scratch_dir() / "demo.csv"));
  EXPECT_EQ(csv.rows.size(), 2000u);
  EXPECT_NE(r.err.find("RMS error"), std::string::npos) << r.err;
}

TEST_F(Cli, BadArgumentsExitWithCodeTwoAndSayWhy) {
  const std::vector<std::pair<std::string, std::string>> cases{
      {"", "subcommand"},
      {"fly", "fly"},
      {"track", "--simulate"},
      {"track --simulate --scene moon", "--scene"},
      {"track --simulate --frames -1", "--frames"},
      {"track --simulate --frames many", "--frames"},
      {"track --simulate --rate 0", "--rate"},
      {"track --simulate --noise-uT -1", "--noise-uT"},
      {"track --simulate --format xml", "--format"},
      {"track --simulate --bogus", "--bogus"},
      // The motion filter follows one magnet.
      {"track --simulate --scene two-magnets --magnets 2 --filter cv", "--filter"},
      {"track --simulate --scene two-magnets --magnets 2 --smooth", "--smooth"},
      {"track --simulate --array does-not-exist.json", "does-not-exist.json"},
  };
  for (const auto& [args, mention] : cases) {
    const CliRun r = run_cli(args);
    EXPECT_EQ(r.exit_code, 2) << "'" << args << "': " << r.err;
    EXPECT_NE(r.err.find(mention), std::string::npos) << "'" << args << "' should mention " << mention << ": " << r.err;
  }
  // An array file that loads but is invalid: the loader's message, naming the field.
  {
    std::ofstream(scratch_dir() / "two.json")
        << R"({"format":"magtrack-array","version":1,"sensors":[{"id":0,"position_mm":[0,0,0]},{"id":1,"position_mm":[1,0,0]}]})";
    const CliRun r = run_cli("track --simulate --array two.json");
    EXPECT_EQ(r.exit_code, 2) << r.err;
    EXPECT_NE(r.err.find("sensors"), std::string::npos) << r.err;
  }
}

TEST_F(Cli, SaturatedSensorsAreExcludedAndTrackingGoesOn) {
  // Sensor 4 sits 4 mm below the circle at z = 26 mm: it saturates (far beyond 500 uT) as the magnet passes.
  std::ofstream(scratch_dir() / "near.json") << R"({"format":"magtrack-array","version":1,"name":"near","units":"mm",
    "sensors":[{"id":0,"position_mm":[0,12,0]},{"id":1,"position_mm":[-10.39,-6,0]},{"id":2,"position_mm":[10.39,-6,0]},
    {"id":3,"position_mm":[0,0,16]},{"id":4,"position_mm":[10,0,22]},{"id":5,"position_mm":[0,12,16]},
    {"id":6,"position_mm":[-12,0,16]},{"id":7,"position_mm":[0,-12,16]}]})";
  const CliRun r = run_cli("track --simulate --frames 200 --no-timing --array near.json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Csv csv = parse_csv(r.out);
  ASSERT_EQ(csv.rows.size(), 200u);
  for (std::size_t i = 0; i < csv.rows.size(); ++i) {
    EXPECT_EQ(csv.rows[i][csv.col("status")], "converged") << "row " << i;
    EXPECT_LT(csv.num(i, "chi2_dof"), 10.0) << "row " << i;
  }
  EXPECT_EQ(r.err.find(" 0 of 1600 sensor readings excluded"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("of 1600 sensor readings excluded"), std::string::npos) << r.err;
}

TEST_F(Cli, UnwritableOutputIsARuntimeFailure) {
  const CliRun r = run_cli("track --simulate --frames 5 -o no-such-dir/poses.csv");
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("no-such-dir/poses.csv"), std::string::npos) << r.err;
}

TEST_F(Cli, CustomArrayFile) {
  const CliRun r = run_cli("track --simulate --frames 100 --quiet --no-timing --array '" MAGTRACK_SOURCE_DIR
                        "/examples/paper-3x5.json'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const CliRun d = run_cli("track --simulate --frames 100 --quiet --no-timing");
  EXPECT_EQ(r.out, d.out) << "examples/paper-3x5.json is the default array";
}

// ---------------------------------------------------------------------------------------------------
// record, replay, stream, track from a source

using Bytes = std::vector<std::uint8_t>;

Bytes read_bytes(const fs::path& p) {
  const std::string s = read_file(p);
  return Bytes(s.begin(), s.end());
}
void write_bytes(const fs::path& p, const Bytes& b) {
  std::ofstream(p, std::ios::binary).write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// Frames the library's decoder finds in `bytes` (K = 8).
std::vector<magtrack::RawFrame> decode(const Bytes& bytes) {
  magtrack::DecoderOptions opt;
  opt.num_sensors = 8;
  opt.aligned_start = true;
  magtrack::FrameDecoder d(opt);
  std::vector<magtrack::RawFrame> frames;
  d.feed(bytes, [&](const magtrack::RawFrame& f) { frames.push_back(f); }, [](const magtrack::SequenceGap&) {});
  return frames;
}

double column_sum(const Csv& csv, const std::string& name) {
  double s = 0.0;
  for (std::size_t i = 0; i < csv.rows.size(); ++i) s += csv.num(i, name);
  return s;
}

TEST_F(Cli, RecordThenReplayGivesTheBytesBackBitForBit) {
  const fs::path dir = scratch_dir();
  CliRun r = run_cli("record --simulate --frames 500 --seed 3 --note 'cli test' -o sim.mtrec");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("500 frames"), std::string::npos) << r.err;
  r = run_cli("replay sim.mtrec -o sim.bin");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("complete"), std::string::npos) << r.err;
  const Bytes bin = read_bytes(dir / "sim.bin");

  // The bytes are the recording's chunks, in order; they are 500 whole frames, sequence 0..499.
  magtrack::RecordingReader reader(dir / "sim.mtrec");
  EXPECT_EQ(reader.metadata().note, "cli test");
  EXPECT_NE(reader.metadata().device_id.find("magtrack-sim seed 3"), std::string::npos);
  EXPECT_FALSE(reader.metadata().geometry_json.empty());
  Bytes joined;
  magtrack::RecordingChunk c;
  std::uint64_t last_time = 0;
  while (reader.next(c)) {
    EXPECT_GE(c.receive_time_ns, last_time);
    last_time = c.receive_time_ns;
    joined.insert(joined.end(), c.bytes.begin(), c.bytes.end());
  }
  EXPECT_TRUE(reader.stats().clean()) << reader.stats().describe();
  EXPECT_EQ(joined, bin);
  ASSERT_EQ(bin.size(), 500u * 53u);
  const std::vector<magtrack::RawFrame> frames = decode(bin);
  ASSERT_EQ(frames.size(), 500u);
  EXPECT_EQ(frames.back().sequence, 499u);

  // Recording the replayed bytes again (from a file and from stdin) and replaying gives them back again.
  ASSERT_EQ(run_cli("record file:sim.bin -o again.mtrec -q").exit_code, 0);
  ASSERT_EQ(run_cli("replay again.mtrec -q -o again.bin").exit_code, 0);
  EXPECT_EQ(read_bytes(dir / "again.bin"), bin);
  ASSERT_EQ(run_cli("record - -o piped.mtrec -q < sim.bin").exit_code, 0);
  const CliRun piped = run_cli("replay piped.mtrec -q");  // to stdout
  ASSERT_EQ(piped.exit_code, 0) << piped.err;
  EXPECT_EQ(Bytes(piped.out.begin(), piped.out.end()), bin);
}

// `track -` from a pipe, blocking or busy-polling (--busy-poll), and from a file redirected to stdin (read
// in blocks): the same rows. --busy-poll says what it did in the summary and refuses --simulate.
TEST_F(Cli, TrackBusyPollFromAPipeGivesTheSameRows) {
  ASSERT_EQ(run_cli("record --simulate --frames 300 -o sim.mtrec -q").exit_code, 0);
  ASSERT_EQ(run_cli("replay sim.mtrec -q -o sim.bin").exit_code, 0);
  const std::string args = "track - --rate 100 --calibration sim:1 --no-timing";
  const CliRun redirected = run_cli(args + " -q < sim.bin");
  ASSERT_EQ(redirected.exit_code, 0) << redirected.err;
  const CliRun piped = run_cli_piped("cat sim.bin", args + " -q");
  ASSERT_EQ(piped.exit_code, 0) << piped.err;
  const CliRun busy = run_cli_piped("cat sim.bin", args + " --busy-poll");
  ASSERT_EQ(busy.exit_code, 0) << busy.err;
  EXPECT_EQ(parse_csv(redirected.out).rows.size(), 299u);  // frame 0 is skipped (joined mid-stream)
  EXPECT_EQ(piped.out, redirected.out);
  EXPECT_EQ(busy.out, redirected.out);
  EXPECT_NE(busy.err.find("busy poll:"), std::string::npos) << busy.err;
  const CliRun simulated = run_cli("track --simulate --busy-poll --frames 5");
  EXPECT_EQ(simulated.exit_code, 2);
  EXPECT_NE(simulated.err.find("--busy-poll"), std::string::npos) << simulated.err;
}

TEST_F(Cli, TrackFromARecordingEqualsTrackFromItsRawBytes) {
  ASSERT_EQ(run_cli("record --simulate --frames 400 -o sim.mtrec -q").exit_code, 0);
  ASSERT_EQ(run_cli("replay sim.mtrec -q -o sim.bin").exit_code, 0);
  const CliRun rec = run_cli("track rec:sim.mtrec --rate 100 --no-timing");
  ASSERT_EQ(rec.exit_code, 0) << rec.err;
  EXPECT_NE(rec.err.find("calibration: the recording's"), std::string::npos) << rec.err;  // stored by record
  const CliRun raw = run_cli("track file:sim.bin --rate 100 --calibration sim:1 --no-timing -q");
  ASSERT_EQ(raw.exit_code, 0) << raw.err;
  const CliRun piped = run_cli("track - --rate 100 --calibration sim:1 --no-timing -q < sim.bin");
  ASSERT_EQ(piped.exit_code, 0) << piped.err;
  const CliRun plain = run_cli("track sim.mtrec --rate 100 --no-timing -q");  // a plain path: sniffed
  // The recording's calibration as a calibration file, given to the raw bytes.
  {
    magtrack::RecordingReader reader(scratch_dir() / "sim.mtrec");
    std::ofstream(scratch_dir() / "cal.json") << reader.metadata().calibration_json;
  }
  const CliRun with_file = run_cli("track file:sim.bin --rate 100 --calibration cal.json --no-timing -q");
  ASSERT_EQ(with_file.exit_code, 0) << with_file.err;
  std::ofstream(scratch_dir() / "bad-cal.json") << R"({"format":"magtrack-calibration","version":1})";
  const CliRun bad_cal = run_cli("track file:sim.bin --calibration bad-cal.json -q");
  EXPECT_EQ(bad_cal.exit_code, 2) << bad_cal.err;
  EXPECT_NE(bad_cal.err.find("bad-cal.json"), std::string::npos) << bad_cal.err;
  EXPECT_EQ(rec.out, plain.out);
  // The recording says it starts at a frame boundary (record --simulate made it), so frame 0 is tracked:
  // the same rows as the simulated run, exactly.
  magtrack::RecordingReader header(scratch_dir() / "sim.mtrec");
  EXPECT_TRUE(header.metadata().starts_at_frame);
  const CliRun simulated = run_cli("track --simulate --frames 400 --no-timing -q");
  ASSERT_EQ(simulated.exit_code, 0);
  const Csv a = parse_csv(rec.out), b = parse_csv(simulated.out);
  ASSERT_EQ(a.header, b.header);
  ASSERT_EQ(a.rows.size(), 400u);
  EXPECT_EQ(a.rows[0][a.col("seq")], "0");
  EXPECT_EQ(rec.out, simulated.out);
  for (std::size_t i = 0; i < a.rows.size(); ++i) EXPECT_EQ(a.rows[i][a.col("status")], "converged") << "row " << i;
  // The raw bytes carry no such statement: to a receiver that may have joined mid-stream the bytes before
  // the first terminator are a partial frame, so frame 0 is discarded (never a frame that was not sent).
  EXPECT_EQ(raw.out, piped.out);
  EXPECT_EQ(raw.out, with_file.out);
  const Csv c = parse_csv(raw.out);
  ASSERT_EQ(c.rows.size(), 399u);
  EXPECT_EQ(c.rows[0][c.col("seq")], "1");
  for (std::size_t i = 1; i < c.rows.size(); ++i) {
    // Frame 1 is a cold start here and a warm fit there; from then on both track the same data.
    EXPECT_NEAR(c.num(i, "x_mm"), a.num(i + 1, "x_mm"), 5e-3) << "row " << i;
  }
  // Host time without --rate: the recorded receive times, 10 ms apart at 100 Hz. A frame gets the time of
  // the chunk that carries its terminator; the simulated wire's chunks (1..128 bytes, stamped with the
  // latest frame's time) hold up to 2 frames more, so a frame's time is up to 2 periods late: 20 ms, plus
  // the ns rounding.
  const Csv host = parse_csv(run_cli("track rec:sim.mtrec --no-timing -q").out);
  ASSERT_EQ(host.rows.size(), 400u);
  EXPECT_NEAR(host.num(399, "time_s") - host.num(0, "time_s"), 3.99, 0.021);
}

TEST_F(Cli, BadStreamsGiveCountedDropsOrClearErrors) {
  const fs::path dir = scratch_dir();
  ASSERT_EQ(run_cli("record --simulate --frames 300 -o sim.mtrec -q").exit_code, 0);
  ASSERT_EQ(run_cli("replay sim.mtrec -q -o sim.bin").exit_code, 0);
  const Bytes bin = read_bytes(dir / "sim.bin");
  const std::size_t f = 53;

  // Garbage: no frame, exit 2 and what to check.
  Bytes garbage(4000);
  std::uint32_t lcg = 7;
  for (auto& b : garbage) b = static_cast<std::uint8_t>((lcg = lcg * 1664525u + 1013904223u) >> 24);
  write_bytes(dir / "garbage.bin", garbage);
  CliRun r = run_cli("track file:garbage.bin -q");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("no frame could be decoded"), std::string::npos) << r.err;

  // Wrong K: the frames are K = 8, the receiver expects 4.
  r = run_cli("track file:sim.bin --sensors 4 --calibration sim:1 -q");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("K = 8"), std::string::npos) << r.err;

  // A truncated frame (10 bytes cut out of frame 100) and an injected 0xFF (inside frame 200).
  Bytes bad(bin.begin(), bin.begin() + static_cast<std::ptrdiff_t>(100 * f + 20));
  bad.insert(bad.end(), bin.begin() + static_cast<std::ptrdiff_t>(100 * f + 30), bin.begin() + static_cast<std::ptrdiff_t>(200 * f + 26));
  bad.push_back(0xFF);
  bad.insert(bad.end(), bin.begin() + static_cast<std::ptrdiff_t>(200 * f + 26), bin.end());
  write_bytes(dir / "bad.bin", bad);
  r = run_cli("track file:bad.bin --calibration sim:1 --rate 100 --no-timing");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  Csv csv = parse_csv(r.out);
  EXPECT_EQ(csv.rows.size(), 299u - 2u);  // frame 0 (sync), 100 and 200 lost
  EXPECT_EQ(column_sum(csv, "missing"), 2.0);
  EXPECT_EQ(column_sum(csv, "rejected"), 3.0);  // the short frame, the two halves of the split one
  for (std::size_t i = 0; i < csv.rows.size(); ++i) {
    const std::string seq = csv.rows[i][csv.col("seq")];
    const bool after_gap = seq == "101" || seq == "201";
    EXPECT_EQ(csv.num(i, "missing"), after_gap ? 1.0 : 0.0) << "seq " << seq;
    EXPECT_EQ(csv.rows[i][csv.col("status")], "converged") << "seq " << seq;
  }
  EXPECT_NE(r.err.find("3 rejected"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("2 missing in 2 gaps"), std::string::npos) << r.err;

  // A recording with a damaged header: a clear error.
  Bytes rec = read_bytes(dir / "sim.mtrec");
  Bytes damaged = rec;
  damaged[20] ^= 0x04;
  write_bytes(dir / "header.mtrec", damaged);
  r = run_cli("track rec:header.mtrec -q");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("header is damaged"), std::string::npos) << r.err;

  // A damaged record in the middle: skipped, counted, the rest tracked; the lost frames show as a gap.
  damaged = rec;
  damaged[rec.size() / 2] ^= 0x10;
  write_bytes(dir / "middle.mtrec", damaged);
  r = run_cli("track rec:middle.mtrec --no-timing");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("DAMAGED: 1 region"), std::string::npos) << r.err;
  csv = parse_csv(r.out);
  EXPECT_LT(csv.rows.size(), 299u);
  EXPECT_GT(csv.rows.size(), 290u);
  EXPECT_GE(column_sum(csv, "missing"), 1.0);

  // A cut-off tail: what is before it is tracked, the cut reported.
  write_bytes(dir / "cut.mtrec", Bytes(rec.begin(), rec.begin() + static_cast<std::ptrdiff_t>(rec.size() * 2 / 3 + 5)));
  r = run_cli("track rec:cut.mtrec --no-timing");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("TRUNCATED"), std::string::npos) << r.err;
  csv = parse_csv(r.out);
  {
    magtrack::RecordingReader cut(dir / "cut.mtrec");  // what is left of it: whole frames, from the first
    magtrack::RecordingChunk chunk;
    std::size_t bytes = 0;
    while (cut.next(chunk)) bytes += chunk.bytes.size();
    EXPECT_TRUE(cut.stats().truncated_tail);
    EXPECT_GT(bytes / f, 100u);
    EXPECT_EQ(csv.rows.size(), bytes / f);
  }
  r = run_cli("replay --info cut.mtrec");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("TRUNCATED"), std::string::npos) << r.err;
  EXPECT_TRUE(r.out.empty());

  // Not a recording at all.
  r = run_cli("replay sim.bin");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("not a magtrack recording"), std::string::npos) << r.err;
  r = run_cli("track no-such-file.bin");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("no-such-file.bin"), std::string::npos) << r.err;
  r = run_cli("record --simulate --frames 10 -o no-such-dir/x.mtrec");
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("no-such-dir/x.mtrec"), std::string::npos) << r.err;
  if (fs::exists("/dev/full")) {  // a full disk: a runtime failure that says so
    r = run_cli("record --simulate --frames 10 -o /dev/full");
    EXPECT_EQ(r.exit_code, 1) << r.err;
    EXPECT_NE(r.err.find("No space left on device"), std::string::npos) << r.err;
  }
}

TEST_F(Cli, TemperatureFarFromTheCalibrationsRaisesTheRecalibrateAlert) {
  CliRun r = run_cli("track --simulate --frames 50 --no-timing -o x.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.err.find("recalibrate"), std::string::npos) << r.err;
  r = run_cli("track --simulate --frames 50 --no-timing --temperature 36 -o x.csv --force");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("11.0 C above the calibration's 25.0 C"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("recalibrate"), std::string::npos) << r.err;
  ASSERT_EQ(run_cli("record --simulate --frames 50 -o sim.mtrec -q").exit_code, 0);
  r = run_cli("track rec:sim.mtrec --temperature 18 -o x.csv --force");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("below the calibration's 25.0 C"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("recalibrate"), std::string::npos) << r.err;
}

TEST_F(Cli, StreamWritesRawCountsOrCalibratedField) {
  ASSERT_EQ(run_cli("record --simulate --frames 50 --scene static -o sim.mtrec -q").exit_code, 0);
  CliRun r = run_cli("stream rec:sim.mtrec --rate 100 -q");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  Csv csv = parse_csv(r.out);
  ASSERT_EQ(csv.header.size(), 2u + 24u + 2u);
  EXPECT_EQ(csv.header[2], "x0");
  EXPECT_EQ(csv.header[25], "z7");
  ASSERT_EQ(csv.rows.size(), 50u);  // the recording starts at a frame: frame 0 is kept
  // The raw counts are the frames' counts, as the library decodes them from the replayed bytes.
  ASSERT_EQ(run_cli("replay sim.mtrec -q -o sim.bin").exit_code, 0);
  const std::vector<magtrack::RawFrame> frames = decode(read_bytes(scratch_dir() / "sim.bin"));
  ASSERT_EQ(frames.size(), 50u);
  for (std::size_t i = 0; i < csv.rows.size(); ++i)
    for (std::size_t c = 0; c < 24; ++c) EXPECT_EQ(csv.num(i, csv.header[2 + c]), frames[i].counts[c]);

  // The field: the simulator's noise-free field at the sensors (the static scene: magnet at (5, -4, 30) mm,
  // moment along (1, 0.5, 0.8), default background), within the noise (0.15 uT) and quantisation.
  magtrack::sim::SceneState state;
  magtrack::Dipole d;
  d.position = Eigen::Vector3d(5e-3, -4e-3, 30e-3);
  d.moment = Eigen::Vector3d(1.0, 0.5, 0.8).normalized() * magtrack::sim::default_magnet_moment();
  state.dipoles.push_back(d);
  state.shapes.push_back(magtrack::sim::MagnetShape::point_dipole());
  state.background = magtrack::sim::kDefaultEarthField;
  const Eigen::Matrix3Xd truth =
      magtrack::sim::SyntheticArray::with_random_errors(magtrack::SensorArray::paper_3_plus_5(), 1).true_field(state);
  r = run_cli("stream rec:sim.mtrec --field --frames 10 -q --format jsonl");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::istringstream lines(r.out);
  std::string line;
  int n = 0;
  while (std::getline(lines, line)) {
    const nlohmann::json j = nlohmann::json::parse(line);
    for (int k = 0; k < 8; ++k)
      for (int i = 0; i < 3; ++i) {
        const std::string key = std::string("b") + "xyz"[i] + std::to_string(k) + "_uT";
        EXPECT_NEAR(j[key].get<double>(), truth(i, k) * 1e6, 1.0) << key;  // 5 sigma of noise + quantisation
      }
    ++n;
  }
  EXPECT_EQ(n, 10);
}

// ---------------------------------------------------------------------------------------------------
// plan

const std::vector<std::string> kPlanColumns{
    "x_mm",           "y_mm",          "z_mm",           "nearest_mm",     "sigma_mm",
    "sigma_x_mm",     "sigma_y_mm",    "sigma_z_mm",     "sigma_m_rel",    "sigma_b0_uT",
    "med_sigma_mm",   "med_sigma_x_mm", "med_sigma_y_mm", "med_sigma_z_mm", "med_sigma_m_rel",
    "med_sigma_b0_uT", "worst_direction", "ratio_max",    "ratio_median",   "sensors_in_range",
    "med_ratio_max",  "med_ratio_median", "med_sensors_in_range", "status", "rule"};

TEST_F(Cli, PlanGivesTheLibraryBoundAtThePaperStaticPoint) {
  for (const int params : {9, 8, 7}) {
    const CliRun r = run_cli("plan --x-mm 0 --y-mm 0 --z-mm 27 --format csv --params " + std::to_string(params));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const Csv csv = parse_csv(r.out);
    ASSERT_EQ(csv.header, kPlanColumns);
    ASSERT_EQ(csv.rows.size(), 1u);
    EXPECT_EQ(csv.rows[0][csv.col("status")], "ok");
    EXPECT_EQ(csv.rows[0][csv.col("rule")], "ok");
    EXPECT_DOUBLE_EQ(csv.num(0, "z_mm"), 27.0);

    // The library, directly: precision_map and DipoleFit::cramer_rao_bound for every default direction.
    magtrack::PrecisionMapOptions o;
    o.x = o.y = {0.0, 0.0, 1e-3};
    o.z = {27e-3, 27e-3, 1e-3};
    ASSERT_TRUE(o.set_parameters(params));
    const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
    const magtrack::PrecisionPoint p = magtrack::precision_map(array, o).points.at(0);
    magtrack::DipoleFit fit(array, o.fit_options());
    double worst = 0.0;
    for (const Eigen::Vector3d& d : o.moment_directions) {
      magtrack::DipoleState truth;
      truth.dipoles[0] = {Eigen::Vector3d(0.0, 0.0, 27e-3), d.normalized() * magtrack::sim::default_magnet_moment()};
      truth.background = magtrack::sim::kDefaultEarthField;
      magtrack::DipoleFitResult b;
      ASSERT_TRUE(fit.cramer_rao_bound(truth, &b));
      worst = std::max(worst, b.dipoles[0].sigma_position.norm());
    }
    EXPECT_NEAR(p.worst.position, worst, 1e-12 * worst);
    EXPECT_NEAR(csv.num(0, "sigma_mm"), worst * 1e3, 1e-5 * worst * 1e3) << params;
    EXPECT_NEAR(csv.num(0, "med_sigma_mm"), p.median.position * 1e3, 1e-5 * p.median.position * 1e3) << params;
    EXPECT_NEAR(csv.num(0, "sigma_b0_uT"), p.worst.background * 1e6, 1e-5 * p.worst.background * 1e6) << params;
    EXPECT_EQ(csv.num(0, "sensors_in_range"), static_cast<double>(p.rule_worst.sensors_in_range));
  }
}

TEST_F(Cli, PlanOutputsParse) {
  const CliRun j = run_cli("plan --x-mm -10:10:5 --y-mm -5:5:5 --z-mm 20:40:10 --format jsonl -o plan.jsonl");
  ASSERT_EQ(j.exit_code, 0) << j.err;
  EXPECT_TRUE(j.out.empty());
  std::ifstream in(scratch_dir() / "plan.jsonl");
  std::string line;
  int n = 0;
  double last_center = 0.0;
  while (std::getline(in, line)) {
    const nlohmann::json o = nlohmann::json::parse(line);
    ASSERT_EQ(o.size(), kPlanColumns.size()) << line;
    for (const std::string& c : kPlanColumns) EXPECT_TRUE(o.contains(c)) << c;
    if (o["x_mm"].get<double>() == 0.0 && o["y_mm"].get<double>() == 0.0) {
      const double s = o["sigma_mm"].get<double>();
      EXPECT_GT(s, last_center) << "the bound grows with z: " << line;
      last_center = s;
    }
    ++n;
  }
  EXPECT_EQ(n, 5 * 3 * 3);

  const CliRun t = run_cli("plan --x-mm -10:10:5 --y-mm -5:5:5 --z-mm 20:40:10");
  ASSERT_EQ(t.exit_code, 0) << t.err;
  for (const char* z : {"z = 20.0 mm", "z = 30.0 mm", "z = 40.0 mm", "y\\x mm", "9 parameters", "7 moment directions"})
    EXPECT_NE(t.out.find(z), std::string::npos) << z << " in\n" << t.out;
  // 3 slices x (title + header + 3 rows).
  EXPECT_EQ(std::count(t.out.begin(), t.out.end(), '\n'), 4 + 3 * (1 + 1 + 1 + 3));
}

TEST_F(Cli, PlanBadRangesExitWithCodeTwoAndSayWhy) {
  const std::vector<std::pair<std::string, std::string>> cases{
      {"plan --z-mm 40:20:5", "--z-mm"},
      {"plan --x-mm 1:2", "--x-mm"},
      {"plan --y-mm -5:5:0", "--y-mm"},
      {"plan --y-mm -5:5:-1", "step"},
      {"plan --x-mm a:b:c", "--x-mm"},
      {"plan --x-mm 0:1:0.000001", "levels"},
      {"plan --params 6", "--params"},
      {"plan --noise-uT 0", "--noise-uT"},
      {"plan --moment-Am2 -1", "--moment-Am2"},
      {"plan --b0-uT 1,2", "--b0-uT"},
      {"plan --format xml", "--format"},
      {"plan --array does-not-exist.json", "does-not-exist.json"},
  };
  for (const auto& [args, mention] : cases) {
    const CliRun r = run_cli(args);
    EXPECT_EQ(r.exit_code, 2) << "'" << args << "': " << r.err;
    EXPECT_NE(r.err.find(mention), std::string::npos) << "'" << args << "' should mention " << mention << ": " << r.err;
  }
  const CliRun r = run_cli("plan --x-mm 0 --y-mm 0 --z-mm 27 -o no-such-dir/plan.txt");
  EXPECT_EQ(r.exit_code, 1) << r.err;
}

// Several magnets: the crossing scenes on their own arrays, tracked with --magnets N. Per identity the
// columns carry the m<i>_ prefix, the scene magnet each identity is matched to never changes (no
// swap), and the RMS position error is within 1.2 times the RMS joint Cramer-Rao bound.
void check_crossing_scene(const std::string& scene, int magnets, int frames) {
  const CliRun r = run_cli(fmt::format("track --simulate --scene {} --magnets {} --frames {} --no-timing --truth", scene, magnets, frames));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Csv csv = parse_csv(r.out);
  ASSERT_EQ(csv.rows.size(), static_cast<std::size_t>(frames));
  std::vector<std::string> expected{"time_s", "seq"};
  for (int i = 1; i <= magnets; ++i)
    for (const char* c : {"x_mm", "y_mm", "z_mm", "mx", "my", "mz", "m_abs", "theta_deg", "phi_deg", "sx_mm", "sy_mm",
                          "sz_mm", "status"})
      expected.push_back("m" + std::to_string(i) + "_" + c);
  for (const char* c : {"b0x_uT", "b0y_uT", "b0z_uT", "residual_uT", "chi2_dof", "magnets", "status", "missing", "rejected"})
    expected.push_back(c);
  for (int i = 1; i <= magnets; ++i)
    for (const char* c : {"truth", "true_x_mm", "true_y_mm", "true_z_mm", "true_mx", "true_my", "true_mz", "err_mm", "crb_mm"})
      expected.push_back("m" + std::to_string(i) + "_" + c);
  for (const char* c : {"true_b0x_uT", "true_b0y_uT", "true_b0z_uT"}) expected.push_back(c);
  ASSERT_EQ(csv.header, expected);
  const magtrack::sim::Scene truth_scene =
      scene == "two-magnets" ? magtrack::sim::Scene::two_magnets() : magtrack::sim::Scene::three_magnets();
  for (int i = 1; i <= magnets; ++i) {
    const std::string m = "m" + std::to_string(i) + "_";
    double sq = 0.0, crb2 = 0.0;
    const double first = csv.num(0, m + "truth");
    for (std::size_t row = 0; row < csv.rows.size(); ++row) {
      ASSERT_EQ(csv.rows[row][csv.col(m + "status")], "converged") << scene << " row " << row;
      ASSERT_EQ(csv.num(row, m + "truth"), first) << scene << ": identity " << i << " swapped at row " << row;
      // The truth columns are the scene's magnet (computed here independently).
      const magtrack::sim::SceneState st = truth_scene.at(csv.num(row, "time_s"));
      const Eigen::Vector3d p = st.dipoles[static_cast<std::size_t>(first - 1)].position * 1e3;
      EXPECT_NEAR(csv.num(row, m + "true_x_mm"), p.x(), 1e-3);
      EXPECT_NEAR(csv.num(row, m + "true_z_mm"), p.z(), 1e-3);
      const Eigen::Vector3d fit(csv.num(row, m + "x_mm"), csv.num(row, m + "y_mm"), csv.num(row, m + "z_mm"));
      EXPECT_NEAR((fit - p).norm(), csv.num(row, m + "err_mm"), 2e-4);
      sq += (fit - p).squaredNorm();
      crb2 += std::pow(csv.num(row, m + "crb_mm"), 2);
    }
    const double n = static_cast<double>(csv.rows.size());
    EXPECT_LT(std::sqrt(sq / n), 1.2 * std::sqrt(crb2 / n))
        << scene << " magnet " << i << ": RMS " << std::sqrt(sq / n) << " mm, RMS bound " << std::sqrt(crb2 / n) << " mm";
  }
  EXPECT_NE(r.err.find("magnet 1"), std::string::npos) << r.err;
}

TEST_F(Cli, TwoMagnetsOnCrossingPathsKeepTheirIdentitiesAtTheBound) { check_crossing_scene("two-magnets", 2, 1000); }
TEST_F(Cli, ThreeMagnetsOnCrossingPathsKeepTheirIdentitiesAtTheBound) { check_crossing_scene("three-magnets", 3, 1000); }

TEST_F(Cli, OneMagnetKeepsItsColumnsAndTooManyMagnetsAreRefused) {
  const CliRun one = run_cli("track --simulate --frames 5 --magnets 1 --no-timing");
  ASSERT_EQ(one.exit_code, 0) << one.err;
  std::vector<std::string> expected = kPoseColumns;
  EXPECT_EQ(parse_csv(one.out).header, expected);
  const CliRun five = run_cli("track --simulate --frames 5 --magnets 5");
  EXPECT_EQ(five.exit_code, 2) << five.err;
  EXPECT_NE(five.err.find("--magnets"), std::string::npos) << five.err;
  // 4 magnets need 27 parameters: the paper's 8 sensors give 24 components.
  const CliRun small = run_cli("track --simulate --frames 5 --magnets 4");
  EXPECT_EQ(small.exit_code, 2) << small.err;
  EXPECT_NE(small.err.find("27 parameters"), std::string::npos) << small.err;
}

}  // namespace
