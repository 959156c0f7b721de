// magtrack-cli list / info / download / acquire / config, run as built against the simulated device
// (sim:, the real firmware on a simulated board), plus their usage errors and exit codes.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <magtrack/geometry.hpp>
#include <magtrack/recording.hpp>

#include "cli_run.hpp"
#include "csv_table.hpp"

namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using ::testing::Not;

const std::string kCli = MAGTRACK_BINARY_DIR "/tools/magtrack-cli";

using magtrack::testing::CliRun;
using magtrack::testing::csv_rows;
std::string slurp(const fs::path& p) { return magtrack::testing::slurp_file(p); }

class DeviceCli : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("magtrack_device_cli_" + std::to_string(::getpid()) + "_" + info->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  // Runs magtrack-cli with `args` (shell syntax) in the scratch directory.
  CliRun run(const std::string& args) { return magtrack::testing::run_in(dir_, "'" + kCli + "' " + args); }
  fs::path dir_;
};

TEST_F(DeviceCli, InfoDescribesTheSimulatedBoard) {
  const CliRun r = run("info -d 'sim:--sensors 0x0F'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("firmware     magtrack-fw"));
  EXPECT_THAT(r.out, HasSubstr("on sim"));
  EXPECT_THAT(r.out, HasSubstr("sensors      K = 4, map 0x0F"));
  EXPECT_THAT(r.out, HasSubstr("rate         100 Sa/s"));
  EXPECT_THAT(r.out, HasSubstr("timing       0 skipped task runs, longest task "));
  EXPECT_THAT(r.out, HasSubstr(" us, 0 sensor data overruns"));
  EXPECT_THAT(r.out, HasSubstr("temperature  n/a (no temperature)"));
  EXPECT_THAT(r.out, HasSubstr("calibration  no recording in the EEPROM"));
}

TEST_F(DeviceCli, ConfigSetsAndReportsWhatTheDeviceConfirmed) {
  CliRun r = run("config -d sim --rate 50 --range 200 --filter 1 --osr 16");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.out, "rate         50 Sa/s\nrange        200 uT\nfilter       1\noversampling 16\n");
  r = run("config -d sim");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("sensors      K = 8, map 0xFF"));
  // Bad values are usage errors, caught before any device is opened.
  for (const char* bad : {"--rate 0", "--rate 201", "--range 300", "--filter 4", "--osr 3"}) {
    r = run(std::string("config -d sim ") + bad);
    EXPECT_EQ(r.exit_code, 2) << bad;
    EXPECT_FALSE(r.err.empty()) << bad;
  }
}

TEST_F(DeviceCli, AcquireRecordsAndShowsTheRecording) {
  CliRun r = run("acquire -d 'sim:--sensors 0x07' --rate 20 --seconds 0.6");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("recording    started: up to 2000 records at 20 Sa/s"));
  EXPECT_THAT(r.out, HasSubstr("K = 3, map 0x07, range 500 uT, 20 Sa/s, temperature not measured"));
  EXPECT_THAT(r.out, Not(HasSubstr(" 0 records")));
  r = run("acquire -d sim --status");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("no recording"));  // a fresh simulator has an empty EEPROM
  r = run("acquire -d sim --rate 100");
  EXPECT_EQ(r.exit_code, 2);  // recording rates stop at 50 Sa/s
}

TEST_F(DeviceCli, DownloadWithoutARecordingSaysWhatToDo) {
  const CliRun r = run("download -d sim -o cal.img");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, HasSubstr("no calibration recording: record one with 'magtrack-cli acquire'"));
  EXPECT_FALSE(fs::exists(dir_ / "cal.img"));
  EXPECT_FALSE(fs::exists(dir_ / "cal.img.part"));
  std::ofstream(dir_ / "keep.img") << "x";
  const CliRun exists = run("download -d sim -o keep.img");
  EXPECT_EQ(exists.exit_code, 2);
  EXPECT_THAT(exists.err, HasSubstr("--force"));
  EXPECT_EQ(run("download -d sim").exit_code, 2);  // -o is required
}

// magtrack-fw-sim --eeprom keeps the simulated EEPROM in a file, so a recording made by one run is
// there for the next, as on a board that was switched off in between.
TEST_F(DeviceCli, RecordingSurvivesTheSessionAndDownloads) {
  const std::string dev = "-d 'sim:--sensors 0x03 --eeprom " + (dir_ / "eeprom.bin").string() + "'";
  CliRun r = run("acquire " + dev + " --rate 25 --seconds 0.5");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = run("acquire " + dev + " --status");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("K = 2, map 0x03, range 500 uT, 25 Sa/s"));
  unsigned records = 0;
  ASSERT_EQ(std::sscanf(r.out.c_str(), "calibration  %u records", &records), 1) << r.out;
  EXPECT_GE(records, 3u);
  r = run("download " + dev + " -o cal.img");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string image = slurp(dir_ / "cal.img");
  EXPECT_THAT(r.err, HasSubstr(std::to_string(image.size()) + " bytes"));
  EXPECT_THAT(r.err, HasSubstr("CRC ok"));
  EXPECT_EQ(image.size(), 16u + records * 2u * 6u);
  ASSERT_GE(image.size(), 16u);
  EXPECT_EQ(image.substr(0, 4), "MTCL");
  EXPECT_FALSE(fs::exists(dir_ / "cal.img.part"));
}

// A device spec as the source of track / record: the firmware simulator streams the paper's magnet on
// its circle (z = 26 mm, r = 10 mm) through the real console, wire format and decoder.
TEST_F(DeviceCli, TrackAndRecordLiveFromTheSimulatedDevice) {
  CliRun r = run("track 'sim:--scene paper-circle' --frames 30 -o poses.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const magtrack::testing::CsvTable csv = magtrack::testing::parse_csv(slurp(dir_ / "poses.csv"));
  ASSERT_GE(csv.header.size(), 5u);
  EXPECT_EQ(std::vector<std::string>(csv.header.begin(), csv.header.begin() + 5),
            (std::vector<std::string>{"time_s", "seq", "x_mm", "y_mm", "z_mm"}));
  for (std::size_t i = 0; i < csv.rows.size(); ++i) {
    // Nominal calibration (no calibration file): within a millimetre of the circle.
    EXPECT_NEAR(std::hypot(csv.num(i, "x_mm"), csv.num(i, "y_mm")), 10.0, 1.0) << "row " << i;
    EXPECT_NEAR(csv.num(i, "z_mm"), 26.0, 1.0) << "row " << i;
  }
  EXPECT_EQ(csv.rows.size(), 30u);
  EXPECT_THAT(r.err, HasSubstr("0 rejected"));

  r = run("record sim --frames 20 -o live.mtrec");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = run("replay live.mtrec -o raw.bin");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("magtrack-fw"));  // the device's id reply is stored as its identity
  EXPECT_GE(fs::file_size(dir_ / "raw.bin"), 20u * 53u);

  // A board with 4 of the array's 8 sensors: --frames counts its frames (K from the stream), so the
  // recording ends instead of waiting for frames of the array's K.
  r = run("record 'sim:--sensors 0x0F' --frames 20 -o four.mtrec");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::size_t at = r.err.find(": ");
  unsigned long decoded = 0;
  ASSERT_NE(at, std::string::npos) << r.err;
  ASSERT_EQ(std::sscanf(r.err.c_str() + at, ": %lu frames decoded", &decoded), 1) << r.err;
  EXPECT_GE(decoded, 20u);
  r = run("replay four.mtrec -o four.bin");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_GE(fs::file_size(dir_ / "four.bin"), 20u * (6u * 4u + 5u));

  r = run("track tcp:127.0.0.1:1 --frames 1");  // nothing listens there
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, HasSubstr("connection refused"));
}

// track from a live device asks it for its identity, sensor map and temperature before streaming and
// its temperature again while streaming: a board warming by 20 C/s passes the calibration's 25 C + 5 C
// within the run and raises the alert, and the replies amid the frames cost no frame.
TEST_F(DeviceCli, LiveTrackReadsTheDeviceTemperatureBeforeAndWhileStreaming) {
  // 400 frames (4 s of the board's 100 Sa/s): long enough that requests sent once the host's read loop
  // runs are answered while it streams, even when a slow host (a sanitizer build) starts the loop with a
  // second of frames already waiting.
  CliRun r = run("track 'sim:--scene paper-circle --temperature 25 --temperature-ramp 20' --calibration sim:1 "
                 "--frames 400 --temperature-interval 0.05 --no-timing -o poses.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("C at start"));  // asked before `start`
  EXPECT_THAT(r.err, HasSubstr("0 rejected"));  // taking the replies out never cuts into a frame
  EXPECT_THAT(r.err, HasSubstr("read "));
  EXPECT_THAT(r.err, HasSubstr("times while streaming"));
  EXPECT_THAT(r.err, HasSubstr("magtrack-cli: warning: temperature"));
  EXPECT_THAT(r.err, HasSubstr("above the calibration's 25.0 C (more than 5.0 C): recalibrate"));
  EXPECT_THAT(r.err, HasSubstr("0 missing in 0 gaps"));  // the simulated board loses no frame (HostBoard::step)
  const std::vector<std::string> rows = csv_rows(dir_ / "poses.csv");
  ASSERT_EQ(rows.size(), 400u);
  double t = 0;
  unsigned first_seq = 0;
  ASSERT_EQ(std::sscanf(rows[0].c_str(), "%lf,%u", &t, &first_seq), 2) << rows[0];
  EXPECT_EQ(first_seq, 0u);  // `start` begins at seq 0, and the stream's first frame is kept

  // --temperature on the command line wins over the device (and nothing is asked while streaming).
  r = run("track 'sim:--scene paper-circle --temperature 40' --calibration sim:1 --frames 20 --temperature 26 -o p.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("temperature 26.0 C is 1.0 C above the calibration's 25.0 C (within 5.0 C)"));
  EXPECT_THAT(r.err, Not(HasSubstr("while streaming")));
  // A board without a thermometer: said, and no alert.
  r = run("track 'sim:--scene paper-circle' --calibration sim:1 --frames 20 --temperature-interval 0.05 -o p.csv --force");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("the device has no thermometer"));
  EXPECT_THAT(r.err, HasSubstr("temperature unknown"));
  EXPECT_THAT(r.err, Not(HasSubstr("warning: temperature")));
}

// The device's sensor map decides K and the columns; when it is not the array's, track says which
// sensors are missing on which side before it starts.
TEST_F(DeviceCli, LiveTrackRefusesADeviceWhoseSensorsAreNotTheArrays) {
  CliRun r = run("track 'sim:--sensors 0x7F' --frames 5 -o p.csv");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("sensor map 0x7F"));
  EXPECT_THAT(r.err, HasSubstr("the device has no sensor 7 of the array"));
  EXPECT_THAT(r.err, Not(HasSubstr("the array has no sensor")));
  // An array of 6 sensors (ids 0..5) for a board with 8.
  magtrack::SensorArray six = magtrack::SensorArray::paper_3_plus_5();
  six.sensors.resize(6);
  six.name = "six";
  std::ofstream(dir_ / "six.json") << six.to_json();
  r = run("track sim --array six.json --frames 5 -o p.csv");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("the array has no sensor 6, 7 of the device"));
  r = run("track 'sim:--sensors 0x3F' --array six.json --sensors 4 --frames 5 -o p.csv");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_THAT(r.err, HasSubstr("--sensors 4: the device sends frames of K = 6"));
  // The matching array: tracked (nominal calibration; the rotating scene has no magnet, so no pose is
  // asserted here, only that the frames of K = 6 are decoded).
  r = run("track 'sim:--sensors 0x3F' --array six.json --frames 5 -o p.csv");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("0 rejected"));
}

// record from a device: the recording says it starts at a frame (DeviceStream sent `start` itself), so
// track from it keeps the first frame: every whole frame recorded becomes a row.
TEST_F(DeviceCli, RecordingOfALiveDeviceKeepsItsFirstFrame) {
  CliRun r = run("record 'sim:--scene paper-circle' --frames 20 -o live.mtrec");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::size_t bytes = 0;
  {
    magtrack::RecordingReader reader(dir_ / "live.mtrec");
    EXPECT_TRUE(reader.metadata().starts_at_frame);
    magtrack::RecordingChunk c;
    while (reader.next(c)) bytes += c.bytes.size();
  }
  ASSERT_GE(bytes, 20u * 53u);
  r = run("track live.mtrec --calibration sim:1 --no-timing -o rows.csv");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.err, HasSubstr("0 rejected"));
  EXPECT_EQ(csv_rows(dir_ / "rows.csv").size(), bytes / 53u);
}

TEST_F(DeviceCli, MissingDevicesAndBadSpecsAreClearErrors) {
  CliRun r = run("info");  // default: USB, and there is no magtrack board here
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, ::testing::AnyOf(HasSubstr("no magtrack device found"), HasSubstr("libusb")));
  r = run("info -d tty:/dev/ttyACM-none");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, HasSubstr("is it plugged in?"));
  r = run("info -d bluetooth:x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("accepted forms"));
  r = run("info -d file:frames.bin");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("commands need a device"));
  r = run("info -d 'exec:/bin/sh -c \"sleep 5\"' --timeout-ms 200");  // a peer that never answers
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, HasSubstr("no reply to 'id' within 200 ms"));
  r = run("list");
  EXPECT_THAT(r.exit_code, ::testing::AnyOf(0, 1));
  if (r.exit_code == 1) {
    EXPECT_THAT(r.err, HasSubstr("packaging/udev/70-magtrack.rules"));
  }
}

// A valid image in the scratch directory: the vector table of magtrack-fw.bin's layout (stack at the
// top of SRAM, every handler Thumb code in the image), then filler.
void write_image(const fs::path& p, std::size_t bytes, std::uint32_t reset_vector = 0x0800'0189) {
  std::vector<char> b(bytes, 0x11);
  auto put = [&](std::size_t i, std::uint32_t w) {
    for (std::size_t k = 0; k < 4; ++k) b[i * 4 + k] = static_cast<char>(w >> (8 * k));
  };
  put(0, 0x2002'0000);
  for (std::size_t i = 1; i < 98; ++i) put(i, i == 1 ? reset_vector : 0x0800'0201);
  std::ofstream(p, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
}

TEST_F(DeviceCli, UpdateRefusesFilesThatAreNotImagesForTheBoard) {
  std::ofstream(dir_ / "empty.bin").close();
  write_image(dir_ / "big.bin", 1024 * 1024 + 1);
  write_image(dir_ / "arm.bin", 4096, 0x0000'0189);
  const std::string elf = "\x7f" "ELF\x01\x01\x01";
  std::ofstream(dir_ / "fw.elf", std::ios::binary) << elf << std::string(4096, '\0');
  for (const auto& [file, why] : std::vector<std::pair<std::string, std::string>>{
           {"empty.bin", "empty.bin: empty file"},
           {"big.bin", "do not fit the 1024 KB flash"},
           {"arm.bin", "reset vector 0x00000189 is not an address inside the image"},
           {"fw.elf", "an ELF file, not a raw image"},
           {"missing.bin", "missing.bin"},
           {".", "firmware image"}}) {
    const CliRun r = run("update -d sim " + file);
    EXPECT_EQ(r.exit_code, 2) << file << ": " << r.err;
    EXPECT_THAT(r.err, HasSubstr(why)) << file;
  }
  EXPECT_EQ(run("update").exit_code, 2);  // the file is required
}

TEST_F(DeviceCli, UpdateStopsWhereTheBoardHasNoBootloader) {
  write_image(dir_ / "fw.bin", 30'000);
  const CliRun r = run("update -d sim fw.bin");
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_THAT(r.err, HasSubstr("fw.bin: 30000 bytes, stack 0x20020000, reset vector 0x08000189"));
  EXPECT_THAT(r.err, HasSubstr("no bootloader entry on this board"));
  EXPECT_THAT(r.out, Not(HasSubstr("updated")));
}

// The image the build makes (firmware cross build) passes the checks; its .elf and .hex are refused.
TEST_F(DeviceCli, UpdateAcceptsTheBuiltImageOnly) {
  const fs::path bin = MAGTRACK_BINARY_DIR "/firmware/magtrack-fw.bin";
  if (!fs::exists(bin)) GTEST_SKIP() << bin << " not built (configured without the firmware)";
  CliRun r = run("update -d sim '" + bin.string() + "'");
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_THAT(r.err, HasSubstr("stack 0x20020000, reset vector 0x0800"));
  EXPECT_THAT(r.err, HasSubstr("no bootloader entry on this board"));
  r = run("update -d sim '" + (bin.parent_path() / "magtrack-fw.elf").string() + "'");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("an ELF file"));
  r = run("update -d sim '" + (bin.parent_path() / "magtrack-fw.hex").string() + "'");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("an Intel HEX file"));
}

TEST_F(DeviceCli, EverySubcommandHasHelp) {
  for (const char* sub : {"list", "info", "download", "acquire", "config", "update"}) {
    const CliRun r = run(std::string(sub) + " --help");
    EXPECT_EQ(r.exit_code, 0) << sub;
    EXPECT_THAT(r.out, HasSubstr("Usage")) << sub;
  }
  EXPECT_THAT(run("info --help").out, HasSubstr("tcp:HOST:PORT"));
  // The device specs only: a file, stdin or a recording is refused as a device, so -d does not offer them.
  for (const char* not_a_device : {"file:PATH", "rec:PATH", "raw bytes from stdin"})
    EXPECT_THAT(run("info --help").out, Not(HasSubstr(not_a_device))) << not_a_device;
}

}  // namespace

namespace {

// A recording of the simulated board (its sensors fed by the synthetic model) stores the exact
// calibration and an identity that names the seed, so tracking the recording converges on every frame
// like tracking the board live.
TEST_F(DeviceCli, ARecordingOfTheSimulatedBoardTracksOnEveryFrame) {
  const CliRun rec = run("record 'sim:--scene paper-circle --seed 3' --frames 200 -o s.mtrec");
  ASSERT_EQ(rec.exit_code, 0) << rec.err;
  const CliRun info = run("replay s.mtrec --info");
  ASSERT_EQ(info.exit_code, 0) << info.err;
  EXPECT_THAT(info.err, HasSubstr("magtrack-sim seed 3"));
  EXPECT_THAT(info.err, Not(HasSubstr("calibration none")));
  const CliRun tr = run("track s.mtrec --no-timing -o s.csv");
  ASSERT_EQ(tr.exit_code, 0) << tr.err;
  EXPECT_THAT(tr.err, HasSubstr("calibration: the recording's"));
  const std::vector<std::string> rows = csv_rows(dir_ / "s.csv");
  ASSERT_GE(rows.size(), 200u);
  for (const std::string& row : rows) EXPECT_THAT(row, HasSubstr(",converged,")) << row;
}

// Tracked live, the simulated board's own exact calibration is used (its seed is in the spec), and a
// board that ends its stream by itself (--seconds) is a failure: exit 1, the rows before it kept.
TEST_F(DeviceCli, LiveSimulatedBoardUsesItsExactCalibrationAndItsEndIsAFailure) {
  const CliRun tr = run("track 'sim:--scene paper-circle --seed 2 --seconds 2' --no-timing -o live.csv");
  EXPECT_EQ(tr.exit_code, 1) << tr.err;
  EXPECT_THAT(tr.err, HasSubstr("exact calibration (seed 2)"));
  EXPECT_THAT(tr.err, HasSubstr("stream ended (a live device never ends it by itself)"));
  EXPECT_THAT(tr.err, HasSubstr("rows before it were written"));
  const std::vector<std::string> rows = csv_rows(dir_ / "live.csv");
  ASSERT_GE(rows.size(), 20u);  // 2 s of board time at its default rate
  for (const std::string& row : rows) EXPECT_THAT(row, HasSubstr(",converged,")) << row;
}

}  // namespace
