// Faults on the virtual device (issue 11): magtrack-fw-sim --fault drops bytes, injects garbage, stalls
// and disconnects the link between the real firmware and the host, and magtrack-cli track reports each:
// the books balance (every frame the board sent is decoded or counted missing, or was lost after the
// last intact one), every rejected run is counted, a disconnect is an error (exit code 1) that keeps the
// rows before it, a stall is a warning and one gap, and the run goes on.
//
// The board prints its own books on stderr at exit (`magtrack-fw-sim: link: N frames sent, ...`), which
// a sim: source shares with magtrack-cli. Waiting is by events (a process ending, a line printed); the
// board runs 10 times real time (--speed 10) so a 20 s stream takes about 2 s.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "cli_run.hpp"
#include "csv_table.hpp"
#include "process.hpp"

namespace {

namespace fs = std::filesystem;
using magtrack::testing::BackgroundProcess;
using magtrack::testing::slurp_file;
using ::testing::HasSubstr;
using namespace std::chrono_literals;

const std::string kBin = MAGTRACK_BINARY_DIR;
const std::string kSim = kBin + "/firmware-host/magtrack-fw-sim";

using ShellRun = magtrack::testing::CliRun;

// The board's books (LinkFaults::report()).
struct LinkBooks {
  unsigned long long sent = 0, damaged = 0, damaged_at_end = 0, dropped = 0, garbage = 0, stalled = 0;
  bool disconnected = false;
};

// The host's books: the summary's decoder line and the rows.
struct HostBooks {
  unsigned long long decoded = 0, rejected = 0, missing = 0, gaps = 0;
  unsigned long long rows = 0, rows_missing = 0, rows_rejected = 0, largest_gap = 0;
};

bool parse_link(const std::string& err, LinkBooks& b) {
  std::smatch m;
  const std::regex line(
      R"(magtrack-fw-sim: link: (\d+) frames sent, (\d+) damaged by faults \((\d+) after the last intact frame\); (\d+) bytes dropped, (\d+) garbage bytes injected, (\d+) frames lost in stalls(; disconnected)?)");
  if (!std::regex_search(err, m, line)) return false;
  b.sent = std::stoull(m[1]);
  b.damaged = std::stoull(m[2]);
  b.damaged_at_end = std::stoull(m[3]);
  b.dropped = std::stoull(m[4]);
  b.garbage = std::stoull(m[5]);
  b.stalled = std::stoull(m[6]);
  b.disconnected = m[7].matched;
  return true;
}

// Sums the `missing` and `rejected` columns of a track CSV, and finds its largest gap.
void add_rows(const std::string& csv, HostBooks& h) {
  const magtrack::testing::CsvTable table = magtrack::testing::parse_csv(csv);
  ASSERT_TRUE(table.has("missing") && table.has("rejected"));
  const std::size_t missing = table.col("missing"), rejected = table.col("rejected");
  for (const std::vector<std::string>& f : table.rows) {
    ASSERT_GT(f.size(), std::max(missing, rejected));
    ++h.rows;
    const unsigned long long gap = std::stoull(f[missing]);
    h.rows_missing += gap;
    h.largest_gap = std::max(h.largest_gap, gap);
    h.rows_rejected += std::stoull(f[rejected]);
  }
}

bool parse_host(const std::string& err, const std::string& csv, HostBooks& h) {
  std::smatch m;
  const std::regex line(R"(decoder +(\d+) frames decoded, (\d+) rejected \(\d+ length, \d+ range, \d+ check\), (\d+) missing in (\d+) gaps)");
  if (!std::regex_search(err, m, line)) return false;
  h.decoded = std::stoull(m[1]);
  h.rejected = std::stoull(m[2]);
  h.missing = std::stoull(m[3]);
  h.gaps = std::stoull(m[4]);
  add_rows(csv, h);
  return true;
}

class DeviceFaults : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = magtrack::testing::test_scratch_dir("magtrack_faults_"); }
  void TearDown() override { fs::remove_all(dir_); }

  // A shell command line in the scratch folder, the build's tools first on PATH.
  ShellRun sh(const std::string& line) {
    return magtrack::testing::run_in(dir_, magtrack::testing::with_build_tools_on_path(kBin, line));
  }

  // Tracks the simulated paper circle (seed 4, its exact calibration) through a link with `faults`.
  ShellRun track(const std::string& faults, const std::string& more = "") {
    return sh("magtrack-cli track 'sim:--scene paper-circle --seed 4 --speed 10 " + faults +
              "' --calibration sim:4 --temperature-interval 0 --no-timing -o run.csv " + more);
  }

  fs::path dir_;
};

// Bytes dropped and garbage injected over a 20 s stream that then disconnects: the host counts every
// damaged frame as missing (or rejected), every rejected run is in the rows, and the books balance.
TEST_F(DeviceFaults, DropAndGarbageAreCountedAndTheBooksBalance) {
  const ShellRun r = track("--fault drop:0.0005 --fault garbage:0.0005 --fault disconnect:20");
  EXPECT_EQ(r.exit_code, 1) << "a disconnect is an error\n" << r.err;
  LinkBooks link;
  HostBooks host;
  ASSERT_TRUE(parse_link(r.err, link)) << r.err;
  ASSERT_TRUE(parse_host(r.err, slurp_file(dir_ / "run.csv"), host)) << r.err;
  std::printf("board: %llu frames sent, %llu damaged (%llu at the end), %llu bytes dropped, %llu garbage bytes\n"
              "host:  %llu decoded, %llu missing in %llu gaps, %llu rejected runs\n",
              link.sent, link.damaged, link.damaged_at_end, link.dropped, link.garbage, host.decoded, host.missing,
              host.gaps, host.rejected);
  EXPECT_TRUE(link.disconnected);
  // 20 s at 100 Sa/s from `ok start`, less the first conversion's few ms after it.
  EXPECT_GE(link.sent, 1990u);
  EXPECT_LE(link.sent, 2000u);
  EXPECT_GT(link.damaged, 0u) << "the faults touched some frames";
  EXPECT_GT(link.dropped, 0u);
  EXPECT_GT(link.garbage, 0u);
  // Every frame sent is decoded, or missing (in a gap before a later frame), or was lost at the end.
  EXPECT_EQ(host.decoded + host.missing + link.damaged_at_end, link.sent);
  EXPECT_EQ(host.decoded, link.sent - link.damaged) << "no damaged frame passed the decoder's checks";
  EXPECT_EQ(host.rows, host.decoded) << "the rows before the disconnect are kept";
  EXPECT_EQ(host.rows_missing, host.missing);
  EXPECT_GT(host.rejected, 0u);
  if (link.damaged_at_end == 0) EXPECT_EQ(host.rows_rejected, host.rejected) << "every rejected run is in a row";
  else EXPECT_LE(host.rows_rejected, host.rejected);
  EXPECT_THAT(r.err, HasSubstr("error")) << "the disconnect is reported";
}

// A disconnect alone: every frame before it is decoded and written, and the run fails with exit code 1.
TEST_F(DeviceFaults, ADisconnectIsAnErrorThatKeepsTheRowsBeforeIt) {
  const ShellRun r = track("--fault disconnect:5");
  EXPECT_EQ(r.exit_code, 1) << r.err;
  LinkBooks link;
  HostBooks host;
  ASSERT_TRUE(parse_link(r.err, link)) << r.err;
  ASSERT_TRUE(parse_host(r.err, slurp_file(dir_ / "run.csv"), host)) << r.err;
  EXPECT_GE(link.sent, 490u) << "5 s at 100 Sa/s";
  EXPECT_LE(link.sent, 500u);
  EXPECT_EQ(link.damaged, 0u);
  EXPECT_EQ(host.decoded, link.sent);
  EXPECT_EQ(host.rows, link.sent);
  EXPECT_EQ(host.missing + host.rejected, 0u);
  EXPECT_THAT(r.err, HasSubstr("magtrack-cli: error:")) << "one line saying what failed";
}

// On a terminal (script(1) gives the run one), record's progress bar is cleared before the silence
// warnings, so each starts a line of its own instead of continuing the bar.
TEST_F(DeviceFaults, SilenceWarningsStartALineOfTheirOwnBesideTheProgressBar) {
  const ShellRun r = sh(
      "script -qec \"magtrack-cli record 'sim:--scene paper-circle --seed 4 --speed 10 --fault stall:5:3' "
      "--frames 1000 --timeout-ms 100 --progress -o run.mtrec\" /dev/null");
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  const std::string& tty = r.out;  // what the terminal showed
  ASSERT_NE(tty.find("  record ["), std::string::npos) << "the bar is drawn on the terminal\n" << tty;
  for (const std::string what : {"magtrack-cli: warning: no data from", "magtrack-cli: data from"}) {
    const std::size_t at = tty.find(what);
    ASSERT_NE(at, std::string::npos) << what << "\n" << tty;
    ASSERT_GT(at, 0u);
    EXPECT_TRUE(tty[at - 1] == '\r' || tty[at - 1] == '\n')
        << "the line before it ends first: ..." << tty.substr(at > 60 ? at - 60 : 0, 120);
  }
}

// A stall: the link sends nothing for 3 s of board time and the frames of that time are lost; the host
// warns of the silence (it is longer than --timeout-ms: 3 s of board time at --speed 10 is at least
// 300 ms of wall time, as the board never skips time), sees one gap of exactly those frames, and tracks on.
TEST_F(DeviceFaults, AStallIsAWarningAndOneGapAndTheRunGoesOn) {
  const ShellRun r = track("--fault stall:5:3", "--frames 1000 --timeout-ms 100");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("magtrack-cli: warning: no data from")) << r.err;
  EXPECT_THAT(r.err, HasSubstr("again after")) << r.err;
  std::smatch spells;
  ASSERT_TRUE(std::regex_search(r.err, spells, std::regex(R"(silence +(\d+) silent spell)"))) << r.err;
  EXPECT_GE(std::stoul(spells[1]), 1u) << "the stall (a loaded machine may add spells of its own)";
  LinkBooks link;
  HostBooks host;
  ASSERT_TRUE(parse_link(r.err, link)) << r.err;
  ASSERT_TRUE(parse_host(r.err, slurp_file(dir_ / "run.csv"), host)) << r.err;
  EXPECT_EQ(link.stalled, 300u) << "3 s at 100 Sa/s";
  EXPECT_EQ(host.rows, 1000u);
  EXPECT_EQ(host.gaps, 1u);
  EXPECT_EQ(host.missing, 300u);
  EXPECT_EQ(host.largest_gap, 300u);
  EXPECT_EQ(host.rejected, 0u) << "a stall cuts at frame boundaries: no partial frame";
}

// The same faults on a board served over TCP: a planned disconnect closes the host's connection (the
// board runs on), and the next host gets a fresh plan.
TEST_F(DeviceFaults, OverTcpADisconnectClosesTheConnectionAndTheBoardRunsOn) {
  BackgroundProcess sim({kSim, "--listen", "tcp:127.0.0.1:0", "--scene", "paper-circle", "--seed", "4", "--speed", "10",
                         "--fault", "disconnect:5"},
                        dir_, dir_ / "sim.out", dir_ / "sim.err");
  ASSERT_TRUE(sim.started());
  std::smatch m;
  const std::regex listening(R"(listening on tcp:127\.0\.0\.1:(\d+))");
  std::string err;
  for (const auto limit = std::chrono::steady_clock::now() + 60s; !std::regex_search(err, m, listening);) {
    int code = 0;
    ASSERT_FALSE(sim.exited(code)) << "magtrack-fw-sim ended (exit " << code << "): " << err;
    ASSERT_LT(std::chrono::steady_clock::now(), limit) << "magtrack-fw-sim did not listen: " << err;
    std::this_thread::sleep_for(20ms);
    err = sim.stderr_text();
  }
  const std::string dev = "tcp:127.0.0.1:" + m[1].str();
  unsigned long long rows = 0;
  for (int host = 0; host < 2; ++host) {
    const std::string csv = "run" + std::to_string(host) + ".csv";
    const ShellRun r = sh("magtrack-cli track " + dev + " --calibration sim:4 --temperature-interval 0 --no-timing -o " + csv);
    EXPECT_EQ(r.exit_code, 1) << "host " << host << ": " << r.err;
    HostBooks books;
    ASSERT_TRUE(parse_host(r.err, slurp_file(dir_ / csv), books)) << r.err;
    EXPECT_GE(books.rows, 490u) << "host " << host << ": 5 s at 100 Sa/s";
    EXPECT_EQ(books.missing + books.rejected, 0u) << "host " << host;
    rows += books.rows;
  }
  EXPECT_EQ(sim.stop(), 0);
  LinkBooks link;
  ASSERT_TRUE(parse_link(sim.stderr_text(), link)) << sim.stderr_text();
  EXPECT_EQ(link.sent, rows) << "every frame sent to either host was decoded";
}

TEST_F(DeviceFaults, BadFaultSpecsAreRefusedNamingTheOption) {
  for (const char* bad : {"drop:2", "garbage:-1", "stall:1", "disconnect:x", "unplug:1"}) {
    const ShellRun r = sh(std::string("magtrack-fw-sim --fault ") + bad);
    EXPECT_EQ(r.exit_code, 2) << bad;
    EXPECT_THAT(r.err, HasSubstr("--fault '" + std::string(bad) + "'")) << r.err;
  }
}

}  // namespace
