// The virtual device (issue 11): magtrack-fw-sim's command line, one board served over TCP across host
// connections, and the product's flow without hardware exactly as docs/walkthrough.md gives it:
// acquire a calibration on the device, download the image, magtrack-calibrate it, track with it.
//
// Waiting is by events (a listener accepting, a process ending, a command returning), with generous
// bounds for a loaded machine or a sanitizer build; no test asserts a duration. --speed 50 makes the
// 200 s acquisition a few seconds of wall time (longer under a sanitizer: the board then simply runs
// slower than asked, never skipping board time).
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <Eigen/Geometry>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <magtrack/calibration_file.hpp>
#include <magtrack/device_client.hpp>
#include <magtrack/geometry.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/transports.hpp>

#include "cli_run.hpp"
#include "csv_table.hpp"
#include "process.hpp"

namespace {

namespace fs = std::filesystem;
using magtrack::testing::BackgroundProcess;
using magtrack::testing::slurp_file;
using ::testing::HasSubstr;
using ::testing::Not;
using namespace std::chrono_literals;

const std::string kBin = MAGTRACK_BINARY_DIR;
const std::string kSim = kBin + "/firmware-host/magtrack-fw-sim";
constexpr double kDeg = std::numbers::pi / 180.0;

using ShellRun = magtrack::testing::CliRun;

class VirtualDevice : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = magtrack::testing::test_scratch_dir("magtrack_vdev_"); }
  void TearDown() override { fs::remove_all(dir_); }

  // Runs a shell command line in the scratch folder with the build's tools first on PATH, so the
  // documented commands run as written.
  ShellRun sh(const std::string& line) {
    return magtrack::testing::run_in(dir_, magtrack::testing::with_build_tools_on_path(kBin, line));
  }

  // `magtrack-fw-sim --listen tcp:127.0.0.1:PORT <args>` in the background on a free port, once it
  // accepts connections. A port taken between choosing and binding it is retried with another.
  std::unique_ptr<BackgroundProcess> listen(const std::vector<std::string>& args, std::uint16_t& port) {
    for (int attempt = 0; attempt < 5; ++attempt) {
      port = magtrack::testing::free_tcp_port();
      std::vector<std::string> argv = {kSim, "--listen", "tcp:127.0.0.1:" + std::to_string(port)};
      argv.insert(argv.end(), args.begin(), args.end());
      auto p = std::make_unique<BackgroundProcess>(argv, dir_, dir_ / "sim.out", dir_ / "sim.err");
      if (!p->started()) break;
      if (magtrack::testing::wait_for_listener(port, 120s, p.get())) return p;
      const std::string err = p->stderr_text();
      p->stop();
      if (err.find("in use") == std::string::npos) {
        ADD_FAILURE() << "magtrack-fw-sim did not listen: " << err;
        return nullptr;
      }
    }
    ADD_FAILURE() << "no free port for magtrack-fw-sim --listen";
    return nullptr;
  }

  fs::path dir_;
};

// ---- the command line --------------------------------------------------------------------------

TEST_F(VirtualDevice, FwSimHelpListsEveryOption) {
  const ShellRun r = sh("magtrack-fw-sim --help");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const char* o : {"--sensors", "--seconds", "--scene", "--seed", "--eeprom", "--temperature",
                        "--temperature-ramp", "--field-uT", "--speed", "--listen", "--hold-p0", "tumble",
                        "paper-circle", "rotating"})
    EXPECT_THAT(r.out, HasSubstr(o));
}

TEST_F(VirtualDevice, FwSimRefusesBadNumbersNamingTheOption) {
  struct Bad {
    const char* args;
    const char* option;
  };
  for (const Bad& b : {Bad{"--speed nan", "--speed"}, Bad{"--speed inf", "--speed"}, Bad{"--speed 0", "--speed"},
                       Bad{"--speed 2000", "--speed"}, Bad{"--seconds -1", "--seconds"},
                       Bad{"--seconds nan", "--seconds"}, Bad{"--temperature nan", "--temperature"},
                       Bad{"--temperature 300", "--temperature"}, Bad{"--temperature-ramp inf", "--temperature-ramp"},
                       Bad{"--scene tumble --field-uT -inf", "--field-uT"}, Bad{"--scene tumble --field-uT 0", "--field-uT"},
                       Bad{"--scene tumble --field-uT 12abc", "--field-uT"}, Bad{"--sensors 0", "--sensors"},
                       Bad{"--sensors 0x100", "--sensors"}, Bad{"--scene moon", "--scene"},
                       Bad{"--seed -1", "--seed"}, Bad{"--listen udp:127.0.0.1:1", "--listen"},
                       Bad{"--listen tcp:127.0.0.1:70000", "--listen"}, Bad{"--listen tcp:127.0.0.1", "--listen"},
                       Bad{"--field-uT 40", "--field-uT"}, Bad{"--speed", "--speed"}, Bad{"--bogus 1", "--bogus"}}) {
    const ShellRun r = sh(std::string("magtrack-fw-sim ") + b.args);
    EXPECT_EQ(r.exit_code, 2) << b.args << ": " << r.err;
    EXPECT_THAT(r.err, HasSubstr(b.option)) << b.args;
  }
}

// Every spelling the program took before it moved to CLI11 still works.
TEST_F(VirtualDevice, FwSimKeepsItsExistingOptionSpellings) {
  const ShellRun r = sh("printf 'id\\r\\ntemp\\r\\n' | magtrack-fw-sim --sensors 0x0F --seconds 0.5 --scene rotating "
                   "--seed 3 --eeprom old.eeprom --temperature 20 --temperature-ramp 0.1");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("ok magtrack-fw 0.1.0 sim k=4"));
  EXPECT_THAT(r.out, HasSubstr("ok temp 20."));
  EXPECT_EQ(fs::file_size(dir_ / "old.eeprom"), 128u * 1024u);  // saved at exit
}

// ---- one board across connections ----------------------------------------------------------------

TEST_F(VirtualDevice, ListenServesOneBoardAcrossConnections) {
  std::uint16_t port = 0;
  auto sim = listen({"--sensors", "0x0F", "--speed", "40", "--eeprom", "kept.eeprom"}, port);
  ASSERT_TRUE(sim);
  const std::string spec = "tcp:127.0.0.1:" + std::to_string(port);
  {  // first host: a setting
    auto t = magtrack::open_transport(spec);
    magtrack::DeviceClient c(*t);
    EXPECT_EQ(c.identify().num_sensors, 4u);
    EXPECT_EQ(c.set_rate(50), 50u);
  }
  {  // second host: the same board remembers it; it starts a recording (40 s of board time) and leaves
    auto t = magtrack::open_transport(spec);
    magtrack::DeviceClient c(*t);
    EXPECT_EQ(c.status().rate, 50u);
    EXPECT_EQ(c.start_recording(), 2000u);
    EXPECT_EQ(c.status().recording, std::optional<bool>(true));
    EXPECT_FALSE(c.calibration_status()) << "still recording: no valid image yet";
  }
  {  // third host: waits for the recording to complete, connection after connection
    const auto limit = std::chrono::steady_clock::now() + 300s;
    for (bool recording = true; recording;) {
      auto t = magtrack::open_transport(spec);
      magtrack::DeviceClient c(*t);
      recording = c.status().recording.value_or(false);
      ASSERT_LT(std::chrono::steady_clock::now(), limit) << "the recording did not complete";
      if (recording) std::this_thread::sleep_for(100ms);
    }
  }
  std::optional<magtrack::CalibrationStatus> cal;
  {  // another host: the recording is there, complete
    auto t = magtrack::open_transport(spec);
    magtrack::DeviceClient c(*t);
    cal = c.calibration_status();
    ASSERT_TRUE(cal);
    EXPECT_EQ(cal->count, 2000u);
    EXPECT_EQ(cal->rate, 50u);
    EXPECT_EQ(cal->num_sensors, 4u);
  }
  EXPECT_EQ(sim->stop(), 0) << sim->stderr_text();  // SIGTERM: saves the EEPROM and exits 0
  // The image outlives the process: a new board on the same file holds it.
  auto t = magtrack::open_transport("sim:--eeprom '" + (dir_ / "kept.eeprom").string() + "'");
  magtrack::DeviceClient c(*t);
  const auto again = c.calibration_status();
  ASSERT_TRUE(again);
  EXPECT_EQ(again->count, cal->count);
}

// --listen pty: the board on a pseudo-terminal, as a USB board is on /dev/ttyACM0; hosts open and
// close its tty one after another and talk to the same board.
TEST_F(VirtualDevice, ListenOnAPseudoTerminalServesOneBoardAcrossOpens) {
  BackgroundProcess sim({kSim, "--listen", "pty", "--scene", "paper-circle", "--seed", "2", "--speed", "10"}, dir_,
                        dir_ / "sim.out", dir_ / "sim.err");
  ASSERT_TRUE(sim.started());
  const std::string marker = "listening on tty:";
  std::string err;
  for (const auto limit = std::chrono::steady_clock::now() + 60s; err.find('\n', err.find(marker)) == std::string::npos;) {
    int code = 0;
    ASSERT_FALSE(sim.exited(code)) << "magtrack-fw-sim ended (exit " << code << "): " << err;
    ASSERT_LT(std::chrono::steady_clock::now(), limit) << "no pseudo-terminal: " << err;
    std::this_thread::sleep_for(20ms);
    err = sim.stderr_text();
    if (err.find(marker) == std::string::npos) err.clear();
  }
  const std::size_t at = err.find(marker) + marker.size() - 4;  // from "tty:"
  const std::string dev = err.substr(at, err.find('\n', at) - at);
  ASSERT_THAT(dev, ::testing::StartsWith("tty:/dev/pts/"));
  ShellRun r = sh("magtrack-cli config -d " + dev + " --rate 50");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = sh("magtrack-cli info -d " + dev);  // another host, the same board: the setting is kept
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("50 Sa/s"));
  r = sh("magtrack-cli track " + dev + " --calibration sim:2 --frames 100 --no-timing -q -o run.csv");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  const std::string rows = slurp_file(dir_ / "run.csv");
  EXPECT_EQ(std::count(rows.begin(), rows.end(), '\n'), 101) << "a header and 100 rows";
  EXPECT_EQ(rows.find(",lost,"), std::string::npos) << "every frame tracked";
  EXPECT_EQ(sim.stop(), 0) << sim.stderr_text();
}

TEST_F(VirtualDevice, ListenRefusesAPortInUse) {
  std::uint16_t port = 0;
  auto first = listen({"--sensors", "0x01"}, port);
  ASSERT_TRUE(first);
  const ShellRun r = sh("magtrack-fw-sim --listen tcp:127.0.0.1:" + std::to_string(port));
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, HasSubstr("in use"));
}

// acquire --wait returns once the recording is complete, and prints it; it is no companion of
// --seconds, --status or --stop.
TEST_F(VirtualDevice, AcquireWaitReturnsWhenTheRecordingIsComplete) {
  ShellRun r = sh("magtrack-cli acquire -d 'sim:--sensors 0x07 --speed 50' --rate 50 --wait");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("recording    started: up to 2000 records at 50 Sa/s"));
  EXPECT_THAT(r.out, HasSubstr("calibration  2000 records, K = 3, map 0x07, range 500 uT, 50 Sa/s"));
  for (const char* other : {"--seconds 1", "--status", "--stop"}) {
    r = sh(std::string("magtrack-cli acquire -d sim --wait ") + other);
    EXPECT_EQ(r.exit_code, 2) << other;
  }
}

// The tumble starts with the recording (the board is turned from the moment it records), so what a
// recording holds depends on the seed only, not on when the host's command arrived: the same seed
// through a sim: spec and through a board served over TCP gives the same image, byte for byte. This is
// what keeps the flow's calibration figures below from varying run to run.
TEST_F(VirtualDevice, AcquisitionsOfOneSeedAreIdenticalWhateverTheHostTiming) {
  ShellRun r = sh("magtrack-cli acquire -d 'sim:--scene tumble --seed 4 --speed 50 --eeprom a.eeprom' --rate 10 --wait");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = sh("magtrack-cli download -d 'sim:--eeprom a.eeprom' -o a.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::uint16_t port = 0;
  auto sim = listen({"--scene", "tumble", "--seed", "4", "--speed", "50"}, port);
  ASSERT_TRUE(sim);
  const std::string dev = "tcp:127.0.0.1:" + std::to_string(port);
  r = sh("magtrack-cli config -d " + dev + " --rate 10 && magtrack-cli acquire -d " + dev + " --wait");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = sh("magtrack-cli download -d " + dev + " -o b.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string a = slurp_file(dir_ / "a.img"), b = slurp_file(dir_ / "b.img");
  EXPECT_EQ(a.size(), 96016u);
  EXPECT_TRUE(a == b) << "two acquisitions of seed 4 differ";
  // A recording of another seed is another recording (the comparison can fail).
  r = sh("magtrack-cli acquire -d 'sim:--scene tumble --seed 5 --speed 50 --eeprom c.eeprom' --rate 10 --wait && "
         "magtrack-cli download -d 'sim:--eeprom c.eeprom' -o c.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_FALSE(slurp_file(dir_ / "c.img") == a);
}

// ---- the flow ------------------------------------------------------------------------------------

// Per-axis errors of a calibration file against the simulator's exact calibration for `seed` (the
// sensor errors every scene of that seed shares), as docs/calibration.md defines them: offsets (nT),
// gains, non-orthogonality angles (deg), and the rotation R_0^T R_k of every sensor k >= 1 (deg).
struct CalibrationErrors {
  std::vector<double> offset_nt, gain, nonorth_deg, rotation_deg;
};

CalibrationErrors errors_against_truth(const magtrack::Calibration& cal, std::uint64_t seed) {
  const magtrack::sim::SyntheticArray a =
      magtrack::sim::SyntheticArray::with_random_errors(magtrack::SensorArray::paper_3_plus_5(), seed);
  CalibrationErrors e;
  EXPECT_EQ(cal.sensors.size(), a.size());
  for (std::size_t k = 0; k < std::min(cal.sensors.size(), a.size()); ++k) {
    EXPECT_EQ(cal.ids.at(k), a.geometry.sensors[k].id);
    const magtrack::SensorCalibration& c = cal.sensors[k];
    const Eigen::Vector3d off = (a.T(k) * (c.offset - a.O(k))).cwiseAbs() * 1e9;
    const Eigen::Vector3d gain = (c.gain - a.errors[k].gain).cwiseAbs();
    const Eigen::Vector3d non = (c.non_orthogonality_deg - a.errors[k].non_orthogonality / kDeg).cwiseAbs();
    for (int i = 0; i < 3; ++i) {
      e.offset_nt.push_back(off[i]);
      e.gain.push_back(gain[i]);
      e.nonorth_deg.push_back(non[i]);
    }
    if (k > 0) e.rotation_deg.push_back(Eigen::AngleAxisd(c.R.transpose() * a.R(0).transpose() * a.R(k)).angle() / kDeg);
  }
  return e;
}

// docs/calibration.md's bounds (offset 20 nT, gain 0.05 %, non-orthogonality and rotation 0.05 deg) sit
// at about 3 standard deviations of each value at N = 2000 and 0.15 uT noise, so as in its accuracy test
// (tests/slow/calibration_accuracy_test.cpp) the 97th percentile of each figure must be within the
// bound (of 24 values: all but at most one) and every value within 1.5 times it.
void expect_within_the_bounds(const CalibrationErrors& e, const std::string& what) {
  const auto check = [&](std::vector<double> v, double bound, const char* name, double scale, const char* unit) {
    std::sort(v.begin(), v.end());
    const double p97 = v[static_cast<std::size_t>(0.97 * static_cast<double>(v.size() - 1))];
    std::printf("%s: %s worst %.4f %s, 97th percentile %.4f (bound %.4f)\n", what.c_str(), name, scale * v.back(), unit,
                scale * p97, scale * bound);
    EXPECT_LT(p97, bound) << what << ": " << name;
    EXPECT_LT(v.back(), 1.5 * bound) << what << ": " << name;
  };
  check(e.offset_nt, 20.0, "offset", 1.0, "nT");
  check(e.gain, 0.05e-2, "gain", 100.0, "%");
  check(e.nonorth_deg, 0.05, "non-orthogonality", 1.0, "deg");
  check(e.rotation_deg, 0.05, "rotation", 1.0, "deg");
}

// The tracked run: at least 99 % of the frames converged, median chi2/dof below 1.5 (about 1 when the
// calibration and the noise model are right).
void expect_a_good_run(const fs::path& csv, const std::string& what) {
  const magtrack::testing::CsvTable table = magtrack::testing::parse_csv(slurp_file(csv));
  ASSERT_TRUE(table.has("status") && table.has("chi2_dof")) << what;
  const std::size_t rows = table.rows.size();
  std::size_t converged = 0;
  std::vector<double> chi2s;
  for (std::size_t i = 0; i < rows; ++i) {
    if (table.text(i, "status") == "converged") ++converged;
    chi2s.push_back(std::strtod(table.text(i, "chi2_dof").c_str(), nullptr));
  }
  ASSERT_EQ(rows, 2000u) << what;
  std::nth_element(chi2s.begin(), chi2s.begin() + static_cast<std::ptrdiff_t>(chi2s.size() / 2), chi2s.end());
  const double median = chi2s[chi2s.size() / 2];
  const double fraction = static_cast<double>(converged) / static_cast<double>(rows);
  std::printf("%s: %zu of %zu frames converged (%.2f %%), median chi2/dof %.3f\n", what.c_str(), converged, rows,
              100 * fraction, median);
  EXPECT_GE(fraction, 0.99) << what;
  EXPECT_LT(median, 1.5) << what;
}

// docs/walkthrough.md, "Calibrate, then track": one running board for acquire and download.
TEST_F(VirtualDevice, FlowAcquireDownloadCalibrateTrack) {
  std::uint16_t port = 0;
  auto sim = listen({"--scene", "tumble", "--seed", "4", "--speed", "50", "--eeprom", "dev.eeprom"}, port);
  ASSERT_TRUE(sim);
  const std::string dev = "tcp:127.0.0.1:" + std::to_string(port);
  ShellRun r = sh("magtrack-cli acquire -d " + dev + " --rate 10 --wait");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("calibration  2000 records, K = 8, map 0xFF, range 500 uT, 10 Sa/s"));
  r = sh("magtrack-cli download -d " + dev + " -o cal.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = sh("magtrack-calibrate cal.img --field-uT 46.5 -o cal.json --report cal.svg");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;  // accepted
  EXPECT_THAT(r.out, HasSubstr("verdict: accepted"));
  EXPECT_TRUE(fs::exists(dir_ / "cal.svg"));
  expect_within_the_bounds(errors_against_truth(magtrack::load_calibration(dir_ / "cal.json"), 4),
                           "tumble seed 4 via --listen");
  r = sh("magtrack-cli track 'sim:--scene paper-circle --seed 4' --calibration cal.json --frames 2000 -o run.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_a_good_run(dir_ / "run.csv", "paper-circle seed 4 with the tumble's calibration");

  // The board kept the image in its EEPROM file: a new board on it holds the same recording.
  EXPECT_EQ(sim->stop(), 0) << sim->stderr_text();
  r = sh("magtrack-cli download -d 'sim:--eeprom dev.eeprom' -o again.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(slurp_file(dir_ / "again.img"), slurp_file(dir_ / "cal.img"));
}

// The same flow with the paper's battery-mode calibration: P0 held at power-up, the board records by
// itself, switches itself off and the program exits; the image is fetched from its EEPROM file.
TEST_F(VirtualDevice, FlowHoldP0DownloadCalibrateTrack) {
  ShellRun r = sh("magtrack-fw-sim --scene tumble --seed 4 --speed 50 --hold-p0 --eeprom p0.eeprom");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("switched itself off"));
  EXPECT_THAT(r.out, Not(HasSubstr("ok record")));  // the board records silently (no host asked)
  r = sh("magtrack-cli download -d 'sim:--eeprom p0.eeprom' -o p0.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("2000 records, K = 8, map 0xFF, range 500 uT, 10 Sa/s"));
  r = sh("magtrack-calibrate p0.img --field-uT 46.5 -o p0.json");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_within_the_bounds(errors_against_truth(magtrack::load_calibration(dir_ / "p0.json"), 4), "tumble seed 4, P0");
  r = sh("magtrack-cli track 'sim:--scene paper-circle --seed 4' --calibration p0.json --frames 2000 -o p0.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_a_good_run(dir_ / "p0.csv", "paper-circle seed 4 with the P0 calibration");
}

// download writes its image to a new temporary (O_EXCL) and renames it: a link planted where the old
// code put its temporary, or at the target itself, is never written through; an existing file needs
// --force, and the device's own EEPROM file is never the output.
TEST_F(VirtualDevice, DownloadNeverWritesThroughALinkNorOverTheDevicesEeprom) {
  ShellRun r = sh("magtrack-fw-sim --scene tumble --seed 4 --speed 50 --hold-p0 --eeprom p0.eeprom");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::ofstream(dir_ / "victim.txt") << "keep me";
  fs::create_symlink(dir_ / "victim.txt", dir_ / "dl.img.part");
  r = sh("magtrack-cli download -d 'sim:--eeprom p0.eeprom' -o dl.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(slurp_file(dir_ / "victim.txt"), "keep me");
  const std::string image = slurp_file(dir_ / "dl.img");
  EXPECT_GT(image.size(), 16u);
  r = sh("magtrack-cli download -d 'sim:--eeprom p0.eeprom' -o dl.img");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("exists"));
  const std::string eeprom = slurp_file(dir_ / "p0.eeprom");
  r = sh("magtrack-cli download -d 'sim:--eeprom p0.eeprom' -o p0.eeprom --force");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("would destroy the input"));
  EXPECT_EQ(slurp_file(dir_ / "p0.eeprom"), eeprom);
  fs::create_symlink(dir_ / "victim.txt", dir_ / "linked.img");
  r = sh("magtrack-cli download -d 'sim:--eeprom p0.eeprom' -o linked.img --force");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_FALSE(fs::is_symlink(dir_ / "linked.img"));  // the link was replaced, not followed
  EXPECT_EQ(slurp_file(dir_ / "linked.img"), image);
  EXPECT_EQ(slurp_file(dir_ / "victim.txt"), "keep me");
}

}  // namespace
