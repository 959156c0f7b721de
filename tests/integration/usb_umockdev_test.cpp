// The libusb transport (libmagtrack/io/transport/usb_transport.cpp) run for real: magtrack-cli list / info /
// track against simulated boards on a umockdev-emulated USB bus (firmware/sim/host/usb_sim_main.cpp). The
// boards are the whole firmware with its real CDC-ACM class, so this covers enumeration from sysfs,
// opening by serial, the string descriptors, claiming, SET_CONTROL_LINE_STATE, bulk OUT commands, bulk
// IN frames into the reader ring, unplugging mid-stream and a second device, without hardware.
// Skipped, saying why, only where umockdev is not installed (scripts/setup-deps.sh installs it).
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "cli_run.hpp"
#include "process.hpp"

namespace {

namespace fs = std::filesystem;
using magtrack::testing::BackgroundProcess;
using magtrack::testing::CliRun;
using magtrack::testing::csv_rows;
using magtrack::testing::run_in;
using magtrack::testing::slurp_file;
using ::testing::HasSubstr;
using ::testing::Not;

const std::string kCli = MAGTRACK_BINARY_DIR "/tools/magtrack-cli";
const std::string kUsbSim = MAGTRACK_USB_SIM;  // empty when umockdev was not found at configure time
const std::string kSerial1 = "534900000000000000000001", kSerial2 = "534900000000000000000002";

class UsbUmockdev : public ::testing::Test {
 protected:
  void SetUp() override {
    if (kUsbSim.empty())
      GTEST_SKIP() << "umockdev is not installed (apt-get install umockdev libumockdev-dev, as "
                      "scripts/setup-deps.sh does): the USB path is not tested";
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() / ("magtrack_usb_" + std::to_string(::getpid()) + "_" + info->name());
    fs::create_directories(dir_);
  }
  void TearDown() override {
    if (bus_) {
      // The bus never complains: no GLib critical or warning, no ioctl it does not know.
      bus_->stop();
      const std::string err = bus_->stderr_text();
      EXPECT_THAT(err, Not(HasSubstr("CRITICAL"))) << err;
      EXPECT_THAT(err, Not(HasSubstr("WARNING"))) << err;
      EXPECT_THAT(err, Not(HasSubstr("unsupported ioctl"))) << err;
    }
    bus_.reset();
    if (!dir_.empty()) fs::remove_all(dir_);
  }

  // Starts magtrack-usb-sim with `devices` boards and waits until it prints its test bed.
  void start_bus(int devices) {
    bus_ = std::make_unique<BackgroundProcess>(
        std::vector<std::string>{kUsbSim, "--devices", std::to_string(devices)}, dir_, dir_ / "bus.out",
        dir_ / "bus.err");
    ASSERT_TRUE(bus_->started());
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    for (;;) {
      const std::string out = slurp_file(dir_ / "bus.out");
      if (const auto at = out.find("UMOCKDEV_DIR="); at != std::string::npos && out.find('\n', at) != std::string::npos) {
        umockdev_dir_ = out.substr(at + 13, out.find('\n', at) - at - 13);
        return;
      }
      int code = 0;
      ASSERT_FALSE(bus_->exited(code)) << "magtrack-usb-sim ended (" << code << "): " << bus_->stderr_text();
      ASSERT_LT(std::chrono::steady_clock::now(), end) << "magtrack-usb-sim did not come up";
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
  // The environment that puts a program on the emulated bus (ASan's link-order check would refuse the
  // preloaded library in the sanitizer build).
  std::string env() const {
    return "env LD_PRELOAD=libumockdev-preload.so.0 UMOCKDEV_DIR='" + umockdev_dir_ +
           "' ASAN_OPTIONS=\"${ASAN_OPTIONS:+$ASAN_OPTIONS:}verify_asan_link_order=0\" ";
  }
  CliRun run(const std::string& args) { return run_in(dir_, env() + "'" + kCli + "' " + args); }
  // The CLI in the background (sh -c, for the environment).
  std::unique_ptr<BackgroundProcess> start_cli(const std::string& args, const std::string& name) {
    return std::make_unique<BackgroundProcess>(
        std::vector<std::string>{"/bin/sh", "-c", "exec " + env() + "'" + kCli + "' " + args}, dir_,
        dir_ / (name + ".out"), dir_ / (name + ".err"));
  }
  // Waits until `csv` has at least `n` rows; false if `cli` ended first or 60 s passed.
  bool wait_for_rows(const fs::path& csv, std::size_t n, BackgroundProcess& cli) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (std::chrono::steady_clock::now() < end) {
      if (fs::exists(csv) && csv_rows(csv).size() >= n) return true;
      int code = 0;
      if (cli.exited(code)) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return false;
  }

  fs::path dir_;
  std::unique_ptr<BackgroundProcess> bus_;
  std::string umockdev_dir_;
};

TEST_F(UsbUmockdev, ListEnumeratesTheBoardAndReadsItsStringDescriptors) {
  start_bus(1);
  const CliRun r = run("list");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("usb:" + kSerial1));
  EXPECT_THAT(r.out, HasSubstr("magtrack sensor array"));  // iProduct, read by a control transfer
  EXPECT_THAT(r.out, HasSubstr("1-1"));                    // the port path from sysfs
}

TEST_F(UsbUmockdev, InfoSendsCommandsAndReadsRepliesOverTheBulkEndpoints) {
  start_bus(1);
  const CliRun r = run("info -d usb");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("firmware     magtrack-fw"));
  EXPECT_THAT(r.out, HasSubstr("serial " + kSerial1));
  EXPECT_THAT(r.out, HasSubstr("sensors      K = 8"));
}

TEST_F(UsbUmockdev, TrackStreamsFramesFromTheBoardByItsSerial) {
  start_bus(1);
  const CliRun r = run("track usb:" + kSerial1 + " --calibration sim:1 --frames 100 -o poses.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto rows = csv_rows(dir_ / "poses.csv");
  ASSERT_EQ(rows.size(), 100u);
  for (const std::string& row : rows) {
    double t = 0, x = 0, y = 0, z = 0;
    unsigned seq = 0;
    ASSERT_EQ(std::sscanf(row.c_str(), "%lf,%u,%lf,%lf,%lf", &t, &seq, &x, &y, &z), 5) << row;
    // The paper's magnet on its 10 mm circle at z = 26 mm, with the board's exact calibration.
    EXPECT_NEAR(std::hypot(x, y), 10.0, 0.5) << row;
    EXPECT_NEAR(z, 26.0, 0.5) << row;
  }
  EXPECT_THAT(r.err, HasSubstr("0 rejected"));
}

TEST_F(UsbUmockdev, UnplugMidStreamIsReportedAsAFailure) {
  start_bus(1);
  auto cli = start_cli("track usb --calibration sim:1 -o poses.csv", "track");
  ASSERT_TRUE(wait_for_rows(dir_ / "poses.csv", 20, *cli)) << slurp_file(dir_ / "track.err");
  ASSERT_EQ(::kill(bus_->pid(), SIGUSR1), 0);
  const int code = cli->wait(std::chrono::seconds(60));
  const std::string err = slurp_file(dir_ / "track.err");
  EXPECT_EQ(code, 1) << err;
  EXPECT_THAT(err, HasSubstr("the source failed mid-stream")) << err;
  EXPECT_GE(csv_rows(dir_ / "poses.csv").size(), 20u) << "the rows before the unplug are kept";
  // The board has left the bus.
  const CliRun r = run("list");
  EXPECT_THAT(r.out, Not(HasSubstr(kSerial1)));
}

TEST_F(UsbUmockdev, TwoBoardsAreListedAndMustBeChosenBySerial) {
  start_bus(2);
  CliRun r = run("list");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("usb:" + kSerial1));
  EXPECT_THAT(r.out, HasSubstr("usb:" + kSerial2));
  r = run("info -d usb");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_THAT(r.err, HasSubstr("2 devices attached; choose one with usb:SERIAL"));
  EXPECT_THAT(r.err, HasSubstr(kSerial2));
  r = run("info -d usb:" + kSerial2);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("serial " + kSerial2));
  r = run("info -d usb:000000000000000000000009");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_THAT(r.err, HasSubstr("no device with serial 000000000000000000000009"));
}

TEST_F(UsbUmockdev, ASecondProgramIsToldTheBoardIsInUse) {
  start_bus(1);
  auto first = start_cli("track usb --calibration sim:1 -o first.csv", "first");
  ASSERT_TRUE(wait_for_rows(dir_ / "first.csv", 5, *first)) << slurp_file(dir_ / "first.err");
  const CliRun r = run("info -d usb");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_THAT(r.err, HasSubstr("another program has the device open"));
  // SIGTERM (a service manager's stop) ends the first run as Ctrl-C does: summary, output, exit 0.
  EXPECT_EQ(first->stop(), 0);
  EXPECT_THAT(slurp_file(dir_ / "first.err"), HasSubstr("(interrupted)"));
}

}  // namespace
