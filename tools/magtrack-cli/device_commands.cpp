// magtrack-cli list / info / download / acquire / config: thin printing over magtrack::DeviceClient.
#include "option_flags.hpp"
#include "device_commands.hpp"

#include <fmt/core.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <thread>

#include "magtrack/calibration_file.hpp"
#include "magtrack/device_client.hpp"
#include "magtrack/dfu.hpp"
#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "magtrack/source.hpp"
#include "magtrack/transports.hpp"
#include "number_options.hpp"
#include "track.hpp"

namespace magtrack::cli {
namespace {

constexpr int kExitOk = 0;
constexpr int kExitRuntime = 1;
constexpr int kExitUsage = 2;

struct UsageProblem : Error {
  using Error::Error;
};

// Options every device subcommand takes.
struct DeviceOptions {
  std::string device = "usb";
  unsigned timeout_ms = 2000;
};

// The device forms of the library's spec list: a file, stdin or a recording is refused as a device,
// so the help does not offer them.
std::string device_spec_help() {
  std::istringstream all(transport_spec_help());
  std::string devices;
  for (std::string line; std::getline(all, line);) {
    const std::size_t start = line.find_first_not_of(' ');
    const std::string spec = start == std::string::npos ? "" : line.substr(start, line.find(' ', start) - start);
    if (spec == "-" || spec.rfind("file:", 0) == 0 || spec.rfind("rec:", 0) == 0) continue;
    devices += line + "\n";
  }
  return devices;
}

void add_device_options(CLI::App* cmd, DeviceOptions& o) {
  cmd->add_option("-d,--device", o.device, "Device spec (default: the one magtrack USB device):\n" + device_spec_help())
      ->capture_default_str();
  cmd->add_option("--timeout-ms", o.timeout_ms, "Reply timeout per command, ms")
      ->check(CLI::Range(1u, 600000u))
      ->capture_default_str();
}

struct Session {
  std::unique_ptr<Transport> transport;
  std::unique_ptr<DeviceClient> client;
};

Session open_session(const DeviceOptions& o) {
  TransportSpec spec;
  try {
    spec = parse_transport_spec(o.device);
  } catch (const Error& e) {
    throw UsageProblem(e.what());
  }
  if (spec.kind == TransportSpec::Kind::kFile || spec.kind == TransportSpec::Kind::kStdin ||
      spec.kind == TransportSpec::Kind::kRecording)
    throw UsageProblem(fmt::format("'{}' is a file or a recording: commands need a device (usb, tty:, tcp:, exec:, sim)",
                                   o.device));
  Session s;
  s.transport = open_transport(spec);
  DeviceClientOptions co;
  co.reply_timeout = std::chrono::milliseconds(o.timeout_ms);
  s.client = std::make_unique<DeviceClient>(*s.transport, co);
  return s;
}

// Runs a subcommand body and ends the program with its exit code (see device_commands.hpp).
template <typename F>
[[noreturn]] void run_and_exit(F&& body) {
  int rc = kExitRuntime;
  try {
    rc = body();
  } catch (const UsageProblem& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", magtrack::cli::with_cli_flags(e.what()));
    rc = kExitUsage;
  } catch (const DeviceError& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", magtrack::cli::with_cli_flags(e.what()));
    rc = kExitRuntime;
  } catch (const std::exception& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", magtrack::cli::with_cli_flags(e.what()));
    rc = kExitRuntime;
  }
  std::fflush(stdout);
  std::fflush(stderr);
  std::exit(rc);
}

std::string hex_map(std::uint32_t map) { return fmt::format("0x{:02X}", map); }

std::string describe_cal(const CalibrationStatus& c) {
  return fmt::format("{} records, K = {}, map {}, range {} uT, {} Sa/s, temperature {}", c.count, c.num_sensors,
                     hex_map(c.map), c.range_ut, c.rate,
                     c.temperature_c ? fmt::format("{:.1f} degC", *c.temperature_c) : std::string("not measured"));
}

// ---- list ------------------------------------------------------------------------------------------

int run_list() {
  const DeviceList list = list_devices();
  if (!list.usb_error.empty()) fmt::print(stderr, "magtrack-cli: warning: {} (listing ttys only)\n", list.usb_error);
  if (list.devices.empty()) {
    fmt::print(stderr,
               "magtrack-cli: no magtrack device found: is it plugged in? see packaging/udev/70-magtrack.rules "
               "(without hardware: magtrack-cli info -d sim)\n");
    return kExitRuntime;
  }
  fmt::print("{:<36} {:<10} {:<26} {:<10} {}\n", "spec", "vid:pid", "serial", "bus-port", "product / note");
  for (const DeviceEntry& d : list.devices) {
    const std::string id = d.vid != 0 ? fmt::format("{:04x}:{:04x}", d.vid, d.pid) : "-";
    std::string what = d.product;
    if (!d.note.empty()) what += (what.empty() ? "" : "; ") + d.note;
    // Serial and product strings are the device's: printed escaped.
    fmt::print("{:<36} {:<10} {:<26} {:<10} {}\n", printable(d.spec), id, d.serial.empty() ? "-" : printable(d.serial),
               d.port_path.empty() ? "-" : d.port_path, what.empty() ? "-" : printable(what));
  }
  return kExitOk;
}

// ---- info ------------------------------------------------------------------------------------------

int run_info(const DeviceOptions& o) {
  Session s = open_session(o);
  DeviceClient& c = *s.client;
  const DeviceIdentity id = c.identify();
  const DeviceSensorMap map = c.sensor_map();
  const DeviceStatus st = c.status();
  fmt::print("device       {}\n", s.transport->description());
  fmt::print("firmware     {} {} on {}\n", printable(id.firmware), printable(id.version), printable(id.board));
  fmt::print("sensors      K = {}, map {}\n", map.num_sensors, hex_map(map.map));
  fmt::print("rate         {} Sa/s\n", st.rate);
  fmt::print("counters     {} frames sent, {} sensor failures, {} transport full, {} clamped, last errors {}\n",
             st.frames, st.sensor_failures, st.transport_full, st.clamped, hex_map(st.last_errors));
  if (st.overruns && st.worst_task_us && st.data_overruns)
    fmt::print("timing       {} skipped task runs, longest task {} us, {} sensor data overruns\n", *st.overruns,
               *st.worst_task_us, *st.data_overruns);
  auto optional_reading = [&](const char* name, auto&& get) {
    try {
      fmt::print("{:<12} {}\n", name, get());
    } catch (const DeviceError& e) {
      fmt::print("{:<12} n/a ({})\n", name, e.reason());
    }
  };
  optional_reading("temperature", [&] { return fmt::format("{:.1f} degC", c.temperature_c()); });
  optional_reading("supply", [&] { return fmt::format("{:.3f} V", c.supply_volts()); });
  const auto cal = c.calibration_status();
  fmt::print("calibration  {}\n", cal ? describe_cal(*cal) : std::string("no recording in the EEPROM"));
  return kExitOk;
}

// ---- download --------------------------------------------------------------------------------------

struct DownloadOptions {
  DeviceOptions device;
  std::string output;
  bool force = false;
  bool quiet = false;
  ProgressMode progress = ProgressMode::kAuto;
};

int run_download(const DownloadOptions& o) {
  try {
    const std::vector<std::filesystem::path> inputs = files_read_by_source(o.device.device);
    refuse_output_over_input(o.output, inputs);
  } catch (const Error& e) {
    throw UsageProblem(e.what());
  }
  if (!o.force && std::filesystem::exists(o.output))
    throw UsageProblem(fmt::format("'{}' exists: choose another file or pass --force", o.output));
  Session s = open_session(o.device);
  const auto cal = s.client->calibration_status();
  if (!cal)
    throw Error("the device holds no calibration recording: record one with 'magtrack-cli acquire' (or button P0)");
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<std::uint8_t> image;
  {
    ProgressLine bar(progress_wanted(o.progress, o.quiet), "download", ProgressLine::Unit::kBytes);
    image = s.client->download_image([&bar](std::size_t done, std::size_t total) {
      bar.update(static_cast<double>(done), static_cast<double>(total));
    });
  }  // the line ends here, also when the download throws
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // Check it (magic, layout, CRC-16; docs/calibration-image.md) before it becomes a file anyone trusts.
  try {
    CalibrationImageInfo info;
    (void)read_calibration_image(image, &info);
  } catch (const Error& e) {
    throw Error(fmt::format("the downloaded image is not valid ({}): download again; if it persists, record again",
                            e.what()));
  }
  // Written to a new temporary beside the target (O_EXCL: never through a planted file or link), then
  // renamed: a failed or interrupted download never leaves half a file.
  try {
    write_file_atomically(o.output,
                          std::string_view(reinterpret_cast<const char*>(image.data()), image.size()),
                          o.force ? Overwrite::kReplace : Overwrite::kRefuse);
  } catch (const Error& e) {
    if (e.kind() == ErrorKind::kInvalidInput) throw UsageProblem(e.what());
    throw;
  }
  if (!o.quiet)
    fmt::print(stderr, "magtrack-cli download: {} bytes ({}; CRC ok) in {:.1f} s -> {}\n", image.size(),
               describe_cal(*cal), seconds, o.output);
  return kExitOk;
}

// ---- acquire ---------------------------------------------------------------------------------------

struct AcquireOptions {
  DeviceOptions device;
  unsigned rate = 0;  // 0: keep the device's
  double seconds = 0.0;
  bool status_only = false;
  bool stop = false;
  bool wait = false;
};

// Polls the device until its calibration recording is over (full, stopped, or P0): `status` says
// `recording=0`; firmware without that field is polled with `cal`, which answers once the image is
// valid. Every poll is a command with its own reply timeout, so a device that goes away is an error.
void wait_for_recording(DeviceClient& c) {
  for (;;) {
    const DeviceStatus st = c.status();
    if (st.recording ? !*st.recording : c.calibration_status().has_value()) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
}

int run_acquire(const AcquireOptions& o) {
  Session s = open_session(o.device);
  DeviceClient& c = *s.client;
  auto show = [&] {
    const auto cal = c.calibration_status();
    fmt::print("calibration  {}\n", cal ? describe_cal(*cal) : std::string("no recording in the EEPROM"));
  };
  if (o.status_only) {
    show();
    return kExitOk;
  }
  if (o.stop) {
    c.stop();
    show();
    return kExitOk;
  }
  if (o.rate != 0) c.set_rate(o.rate);
  const unsigned rate = c.status().rate;
  const unsigned capacity = c.start_recording();
  fmt::print("recording    started: up to {} records at {} Sa/s ({:.0f} s until full)\n", capacity, rate,
             rate == 0 ? 0.0 : capacity / static_cast<double>(rate));
  if (o.wait) {
    std::fflush(stdout);
    wait_for_recording(c);
    const auto cal = c.calibration_status();
    if (!cal) throw Error("the recording ended without a valid image in the EEPROM (an EEPROM failure?): record again");
    fmt::print("calibration  {}\n", describe_cal(*cal));
    return kExitOk;
  }
  if (o.seconds <= 0.0) {
    fmt::print("             it stops when full, with 'magtrack-cli acquire --stop' or with button P0; "
               "'magtrack-cli acquire --status' shows it afterwards\n");
    return kExitOk;
  }
  const auto end = std::chrono::steady_clock::now() +
                   std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(o.seconds));
  while (std::chrono::steady_clock::now() < end)
    std::this_thread::sleep_for(std::min<std::chrono::steady_clock::duration>(end - std::chrono::steady_clock::now(),
                                                                              std::chrono::milliseconds(200)));
  c.stop();
  show();
  return kExitOk;
}

// ---- config ----------------------------------------------------------------------------------------

struct ConfigOptions {
  DeviceOptions device;
  std::optional<unsigned> rate, range, filter, osr;
};

int run_config(const ConfigOptions& o) {
  Session s = open_session(o.device);
  DeviceClient& c = *s.client;
  if (o.rate) fmt::print("rate         {} Sa/s\n", c.set_rate(*o.rate));
  if (o.range) fmt::print("range        {} uT\n", c.set_range(*o.range));
  if (o.filter) fmt::print("filter       {}\n", c.set_filter(*o.filter));
  if (o.osr) fmt::print("oversampling {}\n", c.set_oversampling(*o.osr));
  if (!o.rate && !o.range && !o.filter && !o.osr) {
    const DeviceSensorMap map = c.sensor_map();
    fmt::print("rate         {} Sa/s\n", c.status().rate);
    fmt::print("sensors      K = {}, map {}\n", map.num_sensors, hex_map(map.map));
    fmt::print("             (range, filter and oversampling are set, not read back: pass --range, --filter, --osr)\n");
  }
  return kExitOk;
}


// ---- update ----------------------------------------------------------------------------------------

struct UpdateOptions {
  DeviceOptions device;
  std::string file;
  double wait_s = 10.0;
  bool quiet = false;
  ProgressMode progress = ProgressMode::kAuto;
};

// One progress line per phase ("erase  [####....]  2 / 3 sectors", then write and verify in bytes).
class UpdateBar {
 public:
  explicit UpdateBar(bool shown) : line_(shown, "") {}
  void operator()(DfuPhase phase, std::size_t done, std::size_t total) {
    if (phase != phase_) {
      phase_ = phase;
      line_.next_phase(dfu_phase_name(phase), phase == DfuPhase::kErase ? ProgressLine::Unit::kCount : ProgressLine::Unit::kBytes,
                       "sectors");
    }
    line_.update(static_cast<double>(done), static_cast<double>(total));
  }

 private:
  ProgressLine line_;
  std::optional<DfuPhase> phase_;
};

// The board restarts into its ROM bootloader on `dfu` (unless one is attached already, e.g. started by
// BOOT0); returns what it was running, for the summary.
std::string enter_bootloader(const UpdateOptions& o) {
  std::size_t attached = 0;
  try {
    attached = count_dfu_devices();
  } catch (const Error&) {
    // No USB access at all: open_dfu_device() says so below, after the device had its chance.
  }
  if (attached > 0) return "a board already in its bootloader";
  Session s = open_session(o.device);
  const DeviceIdentity id = s.client->identify();
  const std::string was = fmt::format("{} {} on {}", printable(id.firmware), printable(id.version), printable(id.board));
  s.client->command("dfu");  // "ok dfu: restarting into the ROM bootloader (USB DFU)", or DeviceError
  return was;
}

// The restarted firmware, once it answers again on the same device spec.
std::optional<DeviceIdentity> wait_for_restart(const UpdateOptions& o) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(o.wait_s);
  for (;;) {
    try {
      Session s = open_session(o.device);
      return s.client->identify();
    } catch (const UsageProblem&) {
      throw;
    } catch (const Error&) {
      if (std::chrono::steady_clock::now() >= deadline) return std::nullopt;
      std::this_thread::sleep_for(std::chrono::milliseconds(250));
    }
  }
}

int run_update(const UpdateOptions& o) {
  FirmwareImage image;
  try {
    image = read_firmware_image(o.file);
  } catch (const Error& e) {
    throw UsageProblem(e.what());
  }
  if (!o.quiet)
    fmt::print(stderr, "magtrack-cli update: {}: {} bytes, stack 0x{:08X}, reset vector 0x{:08X}\n", o.file,
               image.bytes.size(), image.initial_sp, image.reset_vector);
  const std::string was = enter_bootloader(o);
  const auto wait = std::chrono::milliseconds(static_cast<long long>(o.wait_s * 1000.0));
  const std::unique_ptr<DfuDevice> dfu = open_dfu_device(wait);
  const auto t0 = std::chrono::steady_clock::now();
  DfuFlashReport report;
  {
    UpdateBar bar(progress_wanted(o.progress, o.quiet));
    report = dfu_flash(*dfu, image, std::ref(bar));
  }
  dfu_leave(*dfu);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!o.quiet)
    fmt::print(stderr, "magtrack-cli update: {} sectors erased, {} bytes written and verified in {:.1f} s (was: {})\n",
               report.sectors_erased, report.bytes_verified, seconds, was);
  const std::optional<DeviceIdentity> now = wait_for_restart(o);
  if (!now)
    throw Error(fmt::format("the image is written and verified, but the device did not answer on '{}' within {} s "
                            "of the restart",
                            o.device.device, o.wait_s));
  fmt::print("updated: {} {} on {}\n", printable(now->firmware), printable(now->version), printable(now->board));
  return kExitOk;
}
}  // namespace

void register_device_commands(CLI::App& app) {
  // The option structs live as long as the program (the callbacks run after parsing).
  static DeviceOptions info_opts;
  static DownloadOptions download_opts;
  static AcquireOptions acquire_opts;
  static ConfigOptions config_opts;
  static UpdateOptions update_opts;

  CLI::App* list = app.add_subcommand("list", "List attached magtrack devices (USB 1209:4d54) and /dev/ttyACM* ports");
  list->callback([] { run_and_exit([] { return run_list(); }); });

  CLI::App* info = app.add_subcommand("info", "Identify a device: firmware, sensors, rate, counters, calibration recording");
  add_device_options(info, info_opts);
  info->footer("Example: magtrack-cli info -d sim\n");
  info->callback([] { run_and_exit([] { return run_info(info_opts); }); });

  CLI::App* download = app.add_subcommand("download", "Download the EEPROM calibration image (header + records) to a file");
  add_device_options(download, download_opts.device);
  download->add_option("-o,--output", download_opts.output, "Output file")->required();
  download->add_flag("--force", download_opts.force, "Overwrite the output file if it exists");
  download->add_flag("-q,--quiet", download_opts.quiet, "No progress bar and no summary");
  add_progress_options(download, download_opts.progress, "the progress bar");
  download->footer("The image format is in docs/protocol.md. Example: magtrack-cli download -o cal.img\n");
  download->callback([] { run_and_exit([] { return run_download(download_opts); }); });

  CLI::App* acquire = app.add_subcommand("acquire", "Start a calibration recording into the device's EEPROM; show its status");
  add_device_options(acquire, acquire_opts.device);
  acquire->add_option("--rate", acquire_opts.rate, "Recording rate, Sa/s (1..50: the EEPROM's write time)")
      ->check(CLI::Range(1u, 50u));
  auto* seconds_opt =
      acquire->add_option("--seconds", acquire_opts.seconds, "Record this long, then stop and show the result")
          ->check(magtrack::tools::number_in(0.0, 1e6, true, "s"));
  auto* status_flag = acquire->add_flag("--status", acquire_opts.status_only, "Only show the stored recording");
  auto* stop_flag =
      acquire->add_flag("--stop", acquire_opts.stop, "Stop a running recording and show it")->excludes(status_flag);
  acquire
      ->add_flag("--wait", acquire_opts.wait,
                 "Return when the recording is complete (full, stopped, or button P0), then show it")
      ->excludes(seconds_opt)
      ->excludes(status_flag)
      ->excludes(stop_flag);
  acquire->footer("Example: magtrack-cli acquire --rate 10 --seconds 200   (move the array through all orientations)\n");
  acquire->callback([] { run_and_exit([] { return run_acquire(acquire_opts); }); });

  CLI::App* update = app.add_subcommand("update", "Write a firmware image to the board over USB DFU, verify it and restart it");
  add_device_options(update, update_opts.device);
  update->add_option("file", update_opts.file, "Raw firmware image (magtrack-fw.bin)")->required();
  update->add_option("--wait-s", update_opts.wait_s, "Wait this long for the bootloader to appear and the firmware to restart, s")
      ->check(magtrack::tools::number_in(0.0, 600.0, true, "s"))
      ->capture_default_str();
  update->add_flag("-q,--quiet", update_opts.quiet, "No progress bar and no summary");
  add_progress_options(update, update_opts.progress, "the progress bars");
  update->footer("The board restarts into the STM32 ROM bootloader (USB DFU 0483:df11), the image is erased, written,\n"
                 "read back and started (docs/devices.md, \"Firmware update\"). Example: magtrack-cli update magtrack-fw.bin\n");
  update->callback([] { run_and_exit([] { return run_update(update_opts); }); });

  CLI::App* config = app.add_subcommand("config", "Set the sampling rate, range, filter and over-sampling");
  add_device_options(config, config_opts.device);
  config->add_option("--rate", config_opts.rate, "Sampling rate, Sa/s (1..200; also picks the over-sampling)")
      ->check(CLI::Range(1u, 200u));
  config->add_option("--range", config_opts.range, "Full scale, uT")->check(CLI::IsMember({200u, 500u}));
  config->add_option("--filter", config_opts.filter, "Noise suppression filter: 0 off, 1 low, 2 middle, 3 high")
      ->check(CLI::Range(0u, 3u));
  config->add_option("--osr", config_opts.osr, "Over-sampling ratio: 1, 2, 4, 8, 16, 32 (after --rate)")
      ->check(CLI::IsMember({1u, 2u, 4u, 8u, 16u, 32u}));
  config->footer("Settings last until the device is reset. Example: magtrack-cli config --rate 100 --range 200\n");
  config->callback([] { run_and_exit([] { return run_config(config_opts); }); });
}

}  // namespace magtrack::cli
