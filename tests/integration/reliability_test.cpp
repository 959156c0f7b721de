// What a hostile or careless user can do to the tools (issue 13): nothing the user owns is destroyed,
// every input is bounded, failures never look like success, untrusted text never reaches the terminal
// raw. Each test runs the built tools as a user would.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "magtrack/calibration_file.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/recording.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/sim_device.hpp"
#include "cli_run.hpp"
#include "process.hpp"

namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using ::testing::Not;

const std::string kCli = MAGTRACK_BINARY_DIR "/tools/magtrack-cli";
const std::string kCalibrate = MAGTRACK_BINARY_DIR "/tools/magtrack-calibrate";

using ToolRun = magtrack::testing::CliRun;

std::string slurp(const fs::path& p) { return magtrack::testing::slurp_file(p); }

class Reliability : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = magtrack::testing::test_scratch_dir("magtrack_reliability_"); }
  void TearDown() override { fs::remove_all(dir_); }

  // Runs `program args` (shell syntax) in the scratch folder, stdin from /dev/null.
  ToolRun run_tool(const std::string& program, const std::string& args) {
    return magtrack::testing::run_in(dir_, "'" + program + "' " + args);
  }
  ToolRun cli(const std::string& args) { return run_tool(kCli, args); }
  ToolRun calibrate(const std::string& args) { return run_tool(kCalibrate, args); }

  // A recording of `frames` simulated frames (the exact calibration stored with it).
  void record(const std::string& name, int frames) {
    const ToolRun r = cli("record --simulate --frames " + std::to_string(frames) + " -o " + name + " -q");
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  fs::path dir_;
};

// ---- Never destroy input or write outside -o --------------------------------------------------------

TEST_F(Reliability, AnOutputThatIsAnInputIsRefusedByNameLinkAndHardLink) {
  record("x.mtrec", 50);
  const std::string before = slurp(dir_ / "x.mtrec");
  fs::create_symlink(dir_ / "x.mtrec", dir_ / "sym.csv");
  fs::create_hard_link(dir_ / "x.mtrec", dir_ / "hard.csv");
  for (const std::string args :
       {"track x.mtrec -o x.mtrec", "track rec:x.mtrec -o sym.csv --force", "track x.mtrec -o hard.csv --force",
        "stream x.mtrec -o x.mtrec --force", "stream rec:x.mtrec -o sym.csv --force",
        "replay x.mtrec -o x.mtrec --force", "replay rec:x.mtrec -o hard.csv --force",
        "record rec:x.mtrec -o x.mtrec --force", "record rec:x.mtrec -o sym.csv --force",
        "track --simulate --frames 5 --array x.mtrec -o hard.csv --force"}) {
    const ToolRun r = cli(args);
    EXPECT_EQ(r.exit_code, 2) << args << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr("would destroy the input")) << args;
    EXPECT_EQ(slurp(dir_ / "x.mtrec"), before) << args;
  }
  // The same file on stdin (track - < x.mtrec): stdin is an input too.
  const std::string cmd = "cd '" + dir_.string() + "' && '" + kCli + "' track - --rate 100 -o hard.csv --force -q < x.mtrec 2>err.txt";
  const int status = std::system(cmd.c_str());
  EXPECT_EQ(WIFEXITED(status) ? WEXITSTATUS(status) : -1, 2) << slurp(dir_ / "err.txt");
  EXPECT_THAT(slurp(dir_ / "err.txt"), HasSubstr("would destroy the input"));
  EXPECT_EQ(slurp(dir_ / "x.mtrec"), before);
}

TEST_F(Reliability, CalibrateNeverWritesOverItsInput) {
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  const auto board = magtrack::sim::SyntheticArray::with_random_errors(array, 3);
  std::ofstream(dir_ / "c.csv") << magtrack::to_calibration_csv(magtrack::sim::attitude_calibration_set(board, 2000, 4));
  const std::string before = slurp(dir_ / "c.csv");
  fs::create_symlink(dir_ / "c.csv", dir_ / "link.json");
  for (const std::string args : {"c.csv -o c.csv --overwrite", "c.csv -o link.json --overwrite",
                                  "c.csv --report c.csv --overwrite", "c.csv -o out.json --report out.json"}) {
    const ToolRun r = calibrate(args);
    EXPECT_EQ(r.exit_code, 2) << args << "\n" << r.err;
    EXPECT_EQ(slurp(dir_ / "c.csv"), before) << args;
  }
  // An existing output needs --overwrite (--force keeps its meaning: write a rejected calibration).
  ToolRun r = calibrate("c.csv -o cal.json");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string first = slurp(dir_ / "cal.json");
  r = calibrate("c.csv -o cal.json --serial 2");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("already exists"));
  EXPECT_THAT(r.err, HasSubstr("--overwrite"));
  EXPECT_EQ(slurp(dir_ / "cal.json"), first);
  r = calibrate("c.csv -o cal.json --serial 2 --overwrite");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(slurp(dir_ / "cal.json"), HasSubstr("\"device_serial\": \"2\""));
}

TEST_F(Reliability, AnExistingOutputIsReplacedOnlyWithForce) {
  ToolRun r = cli("track --simulate --frames 5 -o a.csv -q");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string first = slurp(dir_ / "a.csv");
  for (const std::string args : {"track --simulate --frames 6 -o a.csv", "demo -o a.csv", "plan --z-mm 30 -o a.csv",
                                  "record --simulate --frames 5 -o a.csv"}) {
    r = cli(args);
    EXPECT_EQ(r.exit_code, 2) << args << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr("'a.csv' already exists and would be replaced: use --force")) << args;
    EXPECT_EQ(slurp(dir_ / "a.csv"), first) << args;
  }
  r = cli("track --simulate --frames 6 -o a.csv -q --force");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(slurp(dir_ / "a.csv"), first);
  // --force replaces the name: neither a link's target nor another hard link to the old file is written.
  std::ofstream(dir_ / "victim.txt") << "keep me";
  fs::create_symlink(dir_ / "victim.txt", dir_ / "link.csv");
  fs::create_hard_link(dir_ / "a.csv", dir_ / "a-hard.csv");
  const std::string a_before = slurp(dir_ / "a.csv");
  EXPECT_EQ(cli("track --simulate --frames 5 -o link.csv -q --force").exit_code, 0);
  EXPECT_EQ(cli("track --simulate --frames 5 -o a.csv -q --force").exit_code, 0);
  EXPECT_EQ(slurp(dir_ / "victim.txt"), "keep me");
  EXPECT_FALSE(fs::is_symlink(dir_ / "link.csv"));
  EXPECT_EQ(slurp(dir_ / "a-hard.csv"), a_before);
  // A planted dangling link is not followed, with or without --force.
  fs::create_symlink(dir_ / "elsewhere.txt", dir_ / "b.csv");
  for (const std::string force : {"", " --force"}) {
    r = cli("track --simulate --frames 5 -o b.csv -q" + force);
    EXPECT_NE(r.exit_code, 0) << r.err;
    EXPECT_FALSE(fs::exists(dir_ / "elsewhere.txt"));
  }
  EXPECT_EQ(cli("track --simulate --frames 5 -o /dev/null -q").exit_code, 0);  // a device holds nothing to lose
}

// ---- Bounded resources on any input -------------------------------------------------------------------

TEST_F(Reliability, DevicesPipesAndHugeFilesAreRefusedBeforeReading) {
  ASSERT_EQ(::mkfifo((dir_ / "pipe.json").c_str(), 0600), 0);
  { std::ofstream(dir_ / "huge.json"); }
  fs::resize_file(dir_ / "huge.json", (16u << 20) + 1);  // sparse
  struct Case {
    std::string args, says;
  };
  const std::vector<Case> cli_cases{
      {"track --simulate --frames 5 --array /dev/zero -o t1.csv", "is a character device"},
      {"track --simulate --frames 5 --array /dev/urandom -o t2.csv", "is a character device"},
      {"track --simulate --frames 5 --array pipe.json -o t3.csv", "is a named pipe"},
      {"track --simulate --frames 5 --array huge.json -o t4.csv", "over the 16 MiB limit"},
      {"track --simulate --frames 5 --array . -o t5.csv", "directory"},
      {"track --simulate --frames 5 --calibration /dev/zero -o t6.csv", "is a character device"},
      {"record --simulate --frames 5 --calibration huge.json -o t7.mtrec", "over the 16 MiB limit"},
  };
  for (const Case& c : cli_cases) {
    const ToolRun r = cli(c.args);
    EXPECT_EQ(r.exit_code, 2) << c.args << "\n" << r.err;
    EXPECT_THAT(r.err, HasSubstr(c.says)) << c.args;
  }
  ToolRun r = calibrate("/dev/zero");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("is a character device"));
  r = calibrate("pipe.json");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("is a named pipe"));
  // One CSV line over the limit: refused with the limit named, not after gigabytes.
  std::ofstream(dir_ / "long.csv") << "s0x,s0y,s0z\n" << std::string(5000, '1') << "\n";
  r = calibrate("long.csv");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("line 2: longer than 4096 bytes"));
}

TEST_F(Reliability, APacedReplayCapsTheWaitWhenTheRecordedTimeJumps) {
  {
    magtrack::RecordingWriter w(dir_ / "jump.mtrec", {});
    const std::vector<std::uint8_t> a{1, 2, 3}, b{4, 5};
    ASSERT_TRUE(w.add(a, 1'000));
    ASSERT_TRUE(w.add(b, 1'000'000'000'000'000'000ull));  // 1e18 ns: 31 years later
    ASSERT_TRUE(w.close());
  }
  // Without the cap this would wait 31 years (ctest's timeout would end it).
  const ToolRun r = cli("replay --realtime jump.mtrec -o out.bin");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(slurp(dir_ / "out.bin"), std::string("\x01\x02\x03\x04\x05"));
  EXPECT_THAT(r.err, HasSubstr("the recorded time jumped ahead 1 times: waited 2000 ms each"));
}

// ---- Failures never look like success ------------------------------------------------------------------

TEST_F(Reliability, ZeroFramesIsAnErrorForTrackStreamAndRecord) {
  { std::ofstream(dir_ / "empty.bin"); }
  {
    magtrack::RecordingWriter w(dir_ / "header-only.mtrec", {});
    ASSERT_TRUE(w.close());
  }
  std::ofstream(dir_ / "garbage.bin") << std::string(500, 'x');
  for (const std::string args :
       {"track file:empty.bin -o a.csv", "stream file:empty.bin -o b.csv", "record file:empty.bin -o c.mtrec",
        "track header-only.mtrec -o d.csv", "stream header-only.mtrec -o e.csv", "record rec:header-only.mtrec -o f.mtrec",
        "stream file:garbage.bin -o g.csv", "record file:garbage.bin -o h.mtrec"}) {
    const ToolRun r = cli(args);
    EXPECT_EQ(r.exit_code, 2) << args << "\n" << r.err;
    EXPECT_THAT(r.err, ::testing::AnyOf(HasSubstr("no data to decode"), HasSubstr("no frame could be decoded"))) << args;
  }
}

TEST_F(Reliability, ARejectedCalibrationIsUsedOnlyForItsAcceptedSensorsAndSaysSo) {
  record("x.mtrec", 60);
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  magtrack::Calibration cal =
      magtrack::sim::exact_calibration(magtrack::sim::SyntheticArray::with_random_errors(array, 1));
  cal.accepted = false;
  cal.sensors[7].accepted = false;
  cal.sensors[7].reasons = {"coverage 0.4 below 0.6"};
  cal.reasons = {"sensor 7: coverage 0.4 below 0.6"};
  magtrack::save_calibration(cal, dir_ / "half.json");
  ToolRun r = cli("track x.mtrec --calibration half.json -o a.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("warning: the calibration (--calibration half.json) was rejected by its quality gates: "
                               "using only its accepted sensors 0, 1, 2, 3, 4, 5, 6 (rejected: 7)"));
  EXPECT_THAT(r.err, HasSubstr("60 converged"));
  for (auto& s : cal.sensors) s.accepted = false;
  magtrack::save_calibration(cal, dir_ / "none.json");
  r = cli("track x.mtrec --calibration none.json -o b.csv");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("accepts 0 sensors (none), too few for a fit"));
}

TEST_F(Reliability, RecordsCutOutOfARecordingAreReported) {
  const fs::path path = dir_ / "full.mtrec";
  std::vector<std::uint64_t> offsets;
  {
    magtrack::RecordingWriter w(path, {});
    for (int i = 0; i < 300; ++i) {
      const std::vector<std::uint8_t> bytes(10, static_cast<std::uint8_t>(i));
      ASSERT_TRUE(w.add(bytes, 1000u * static_cast<std::uint64_t>(i + 1)));
    }
    ASSERT_TRUE(w.close());
  }
  {
    magtrack::RecordingReader reader(path);
    magtrack::RecordingChunk c;
    while (reader.next(c)) offsets.push_back(c.file_offset);
  }
  ASSERT_EQ(offsets.size(), 300u);
  // Cut records 100..199 out: every remaining record is intact, only the count tells.
  const std::string all = slurp(path);
  std::ofstream(dir_ / "cut.mtrec", std::ios::binary) << all.substr(0, offsets[100]) << all.substr(offsets[200]);
  ToolRun r = cli("replay --info full.mtrec");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("complete"));
  r = cli("replay --info cut.mtrec");
  EXPECT_THAT(r.err, HasSubstr("INCOMPLETE: the end record counts 300 chunks, 3000 bytes, the file holds 200 chunks, "
                               "2000 bytes"));
  EXPECT_THAT(r.err, Not(HasSubstr("complete (closed")));
}

// The processes whose parent is `parent` (from /proc/<pid>/stat: "pid (comm) state ppid ...").
std::vector<pid_t> children_of(pid_t parent) {
  std::vector<pid_t> out;
  for (const auto& entry : fs::directory_iterator("/proc")) {
    const std::string name = entry.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    const std::string stat = slurp(entry.path() / "stat");
    const std::size_t close = stat.rfind(')');
    if (close == std::string::npos) continue;
    char state = 0;
    int ppid = 0;
    if (std::sscanf(stat.c_str() + close + 1, " %c %d", &state, &ppid) == 2 && ppid == parent)
      out.push_back(static_cast<pid_t>(std::stoi(name)));
  }
  return out;
}

std::size_t lines_in(const fs::path& p) {
  const std::string text = slurp(p);
  return static_cast<std::size_t>(std::count(text.begin(), text.end(), '\n'));
}

// Waits (for events: the rows file growing, at most a minute) until `cli_run` has written 20 rows to
// `rows`; returns its child processes then (the simulated board of a sim: source).
std::vector<pid_t> board_once_rows_arrive(magtrack::testing::BackgroundProcess& cli_run, const fs::path& rows) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  std::vector<pid_t> board;
  while (std::chrono::steady_clock::now() < deadline) {
    board = children_of(cli_run.pid());
    if (!board.empty() && fs::exists(rows) && lines_in(rows) > 20) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return board;
}

// A device that stops sending (its process stopped with SIGSTOP: the bytes simply stop, as from a hung
// board) is warned about after --timeout-ms, and --silence-timeout ends the run: exit 1, rows kept.
TEST_F(Reliability, ASilentDeviceIsReportedAndTheSilenceTimeoutEndsTheRun) {
  magtrack::testing::BackgroundProcess cli_run(
      {kCli, "track", "sim:--scene paper-circle", "--timeout-ms", "300", "--silence-timeout", "1.5", "--no-timing",
       "-o", (dir_ / "live.csv").string()},
      dir_, dir_ / "out.txt", dir_ / "err.txt");
  ASSERT_TRUE(cli_run.started());
  // Wait for rows (an event: the file grows), then stop the board.
  const std::vector<pid_t> board = board_once_rows_arrive(cli_run, dir_ / "live.csv");
  ASSERT_EQ(board.size(), 1u) << cli_run.stderr_text();
  ASSERT_GT(lines_in(dir_ / "live.csv"), 20u) << cli_run.stderr_text();
  ASSERT_EQ(::kill(board[0], SIGSTOP), 0);
  const int code = cli_run.wait(std::chrono::seconds(60));
  ::kill(board[0], SIGCONT);
  const std::string err = cli_run.stderr_text();
  EXPECT_EQ(code, 1) << err;
  EXPECT_THAT(err, HasSubstr("warning: no data from sim:--scene paper-circle for 0.3 s (--timeout-ms"));
  EXPECT_THAT(err, HasSubstr("(the silence timeout); the "));
  EXPECT_THAT(err, HasSubstr("rows before it were written"));
  EXPECT_THAT(err, HasSubstr("silent spell (no byte for --timeout-ms or longer), longest "));
  EXPECT_GT(lines_in(dir_ / "live.csv"), 20u);
}

// A live source killed mid-stream (the board's process gets SIGKILL) ends the run as a failure: exit 1,
// the reason, and the rows before it kept.
TEST_F(Reliability, ALiveSourceThatDiesMidStreamIsAFailure) {
  magtrack::testing::BackgroundProcess cli_run(
      {kCli, "track", "sim:--scene paper-circle", "--no-timing", "-o", (dir_ / "live.csv").string()}, dir_,
      dir_ / "out.txt", dir_ / "err.txt");
  ASSERT_TRUE(cli_run.started());
  const std::vector<pid_t> board = board_once_rows_arrive(cli_run, dir_ / "live.csv");
  ASSERT_EQ(board.size(), 1u) << cli_run.stderr_text();
  ASSERT_EQ(::kill(board[0], SIGKILL), 0);
  const int code = cli_run.wait(std::chrono::seconds(60));
  const std::string err = cli_run.stderr_text();
  EXPECT_EQ(code, 1) << err;
  EXPECT_THAT(err, HasSubstr("rows before it were written"));
  EXPECT_GT(lines_in(dir_ / "live.csv"), 20u);
}

// ---- Strict, safe input handling ---------------------------------------------------------------------

TEST_F(Reliability, CalibrationFilesAreStrictAndErrorsNameTheFileAndTheField) {
  record("x.mtrec", 10);
  const magtrack::SensorArray array = magtrack::SensorArray::paper_3_plus_5();
  const std::string good = magtrack::calibration_to_json(
      magtrack::sim::exact_calibration(magtrack::sim::SyntheticArray::with_random_errors(array, 1)));
  std::string typo = good;
  typo.replace(typo.find("\"date\""), 6, "\"dtae\"");
  std::ofstream(dir_ / "typo.json") << typo;
  std::string overflow = good;
  const std::size_t at = overflow.find("\"mounting_deg\": ") + 16;
  overflow.replace(at, overflow.find_first_of(",\n", at) - at, "1e999");
  std::ofstream(dir_ / "overflow.json") << overflow;
  ToolRun r = cli("track x.mtrec --calibration typo.json -o a.csv");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("typo.json: dtae: unknown field"));
  r = cli("track x.mtrec --calibration overflow.json -o b.csv");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("overflow.json: sensors[0].derived.mounting_deg: expected a finite number"));
}

TEST_F(Reliability, NonFiniteAndAbsurdNumbersAreRefusedWithTheirRange) {
  record("x.mtrec", 10);  // so that the number, not a missing file, is what is refused
  for (const std::string args :
       {"track --simulate --frames 1 --temperature nan", "track --simulate --frames 1 --temperature inf",
        "track --simulate --frames 1 --rate nan", "track --simulate --frames 1 --noise-uT 1e300",
        "track --simulate --frames 1 --max-chi2 -1", "demo --noise-uT nan -o d.csv",
        "record --simulate --duration inf -o r.mtrec", "replay x.mtrec --speed nan -o r.bin", "plan --moment-Am2 nan",
        "stream x.mtrec --rate 1e999 -o s.csv"}) {
    const ToolRun r = cli(args);
    EXPECT_EQ(r.exit_code, 2) << args << "\n" << r.err;
    EXPECT_THAT(r.err, ::testing::AnyOf(HasSubstr("is not a finite number"), HasSubstr("is out of range"))) << args;
    EXPECT_LT(r.err.size(), 400u) << args << ": " << r.err;  // no 300-digit echo
  }
  ToolRun r = cli("track --simulate --noise-uT 1e300");
  EXPECT_THAT(r.err, HasSubstr("out of range [0, 1000] uT"));
  r = calibrate("x.csv --field-uT nan");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("not a finite number"));
}

TEST_F(Reliability, UntrustedTextIsPrintedEscaped) {
  {
    magtrack::RecordingMetadata m;
    m.device_id = "evil\x1b[2J\r\nmagtrack-cli: fake line";
    m.note = std::string("bell\a nul\0 end", 14);
    m.transport = "tty\x1b]0;title\x07";
    magtrack::RecordingWriter w(dir_ / "evil.mtrec", m);
    ASSERT_TRUE(w.close());
  }
  const ToolRun r = cli("replay --info evil.mtrec");
  EXPECT_EQ(r.err.find('\x1b'), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find('\a'), std::string::npos);
  EXPECT_EQ(r.err.find('\r'), std::string::npos);
  EXPECT_EQ(r.err.find(std::string(1, '\0')), std::string::npos);
  EXPECT_THAT(r.err, HasSubstr("evil\\x1b[2J\\x0d\\x0amagtrack-cli: fake line"));
  EXPECT_THAT(r.err, HasSubstr("bell\\x07 nul\\x00 end"));
}

TEST_F(Reliability, MessagesNameTheRealReason) {
  fs::create_directories(dir_ / "cal.json");
  ToolRun r = cli("track --simulate --frames 5 --calibration cal.json -o a.csv");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("cal.json: is a directory, not a calibration file"));
  // An erased EEPROM (every byte 0xFF) is an image, and said to be empty; a CSV may start with a BOM.
  std::ofstream(dir_ / "erased.img", std::ios::binary) << std::string(4096, '\xff');
  r = calibrate("erased.img");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("all 4096 bytes are 0xFF: an erased EEPROM"));
  std::ofstream(dir_ / "bom.csv", std::ios::binary) << "\xef\xbb\xbfs0x,s0y,s0z\n1,2,3\n";
  r = calibrate("bom.csv");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("1 readings of 1 sensors"));  // the header was read: the BOM is no column
  // Receive times that go backwards: a duration, not 2^64 ns.
  {
    magtrack::RecordingWriter w(dir_ / "back.mtrec", {});
    const std::vector<std::uint8_t> a{1}, b{2};
    ASSERT_TRUE(w.add(a, 50'000'000'000ull));
    ASSERT_TRUE(w.add(b, 30'000'000'000ull));
    ASSERT_TRUE(w.close());
  }
  r = cli("replay --info back.mtrec");
  EXPECT_THAT(r.err, HasSubstr("0.000 s recorded (the time goes backwards 1 times)"));
}

}  // namespace
