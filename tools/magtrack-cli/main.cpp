// magtrack-cli: tracking from the command line. Thin: argument parsing here (one register_<subcommand>
// each), printing in track.cpp (track, demo, view; its server in serve.cpp), record.cpp (record, replay, stream), plan.cpp and
// device_commands.cpp; the pipeline is the library's magtrack::Session.
//
// Exit codes: 0 ok (also --help, --version), 1 runtime failure, 2 usage error or bad input.
#include <CLI/CLI.hpp>
#include <fmt/core.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <map>
#include <string>

#include "option_flags.hpp"
#include "device_commands.hpp"
#include "number_options.hpp"
#include "magtrack/version.hpp"
#include "plan.hpp"
#include "plot.hpp"
#include "record.hpp"
#include "track.hpp"

namespace {

constexpr int kExitOk = 0;
constexpr int kExitRuntime = 1;
constexpr int kExitUsage = 2;

const std::map<std::string, magtrack::cli::OutputFormat> kFormats{{"csv", magtrack::cli::OutputFormat::kCsv},
                                                                   {"jsonl", magtrack::cli::OutputFormat::kJsonl}};

// Number validators with messages that say what is wanted (CLI11's own print the whole double range).
using magtrack::tools::parse_finite;
const CLI::Validator kCount(
    [](std::string& text) -> std::string {
      const bool digits = !text.empty() && text.find_first_not_of("0123456789") == std::string::npos;
      errno = 0;
      if (digits) static_cast<void>(std::strtoull(text.c_str(), nullptr, 10));
      if (!digits || errno == ERANGE) return magtrack::tools::shown(text) + " is not a whole number in 0..2^64-1";
      return {};
    },
    "COUNT", "count");
const CLI::Validator kProbability(
    [](std::string& text) -> std::string {
      double x = 0.0;
      if (!parse_finite(text, x) || !(x >= 0.0 && x <= 1.0)) return magtrack::tools::shown(text) + " is not a probability in [0, 1]";
      return {};
    },
    "0..1", "probability");

using magtrack::tools::number_in;
const CLI::Validator kRateHz = number_in(0.0, 100'000.0, true, "Hz");
const CLI::Validator kNoiseUt = number_in(0.0, 1000.0, false, "uT");
const CLI::Validator kTemperatureC = number_in(-60.0, 150.0, false, "degC");
const CLI::Validator kSpeed = number_in(0.0, 1e6, true, "x real time");
const CLI::Validator kChi2 = number_in(0.0, 1e6, false, "");

const char* const kSourceHelp =
    "Source: rec:FILE (a recording), file:FILE (raw frame bytes), - (stdin), a plain path (a recording when it "
    "is one, else raw bytes), or a device: usb, usb:SERIAL, tty:/dev/ttyACM0, tcp:HOST:PORT, exec:CMD, 'sim:ARGS' "
    "(docs/devices.md)";

// --timeout-ms and --silence-timeout of the commands that read a source (a live one can fall silent).
void add_silence_options(CLI::App* cmd, double& timeout_ms, double& silence_timeout_s) {
  cmd->add_option("--timeout-ms", timeout_ms, "Live source: warn when no byte has come for this long, ms (0: never)")
      ->check(CLI::Range(0.0, 86'400'000.0))
      ->capture_default_str();
  cmd->add_option("--silence-timeout", silence_timeout_s,
                  "Live source: end the run with exit code 1 after this many seconds without a byte (0: never)")
      ->check(CLI::Range(0.0, 86'400.0))
      ->capture_default_str();
}

// Options shared by `track` and `demo`. `demo` has no source, so its help speaks of the simulation only.
enum class Sources { kSimulatedOnly, kAlsoASource };
void add_sim_options(CLI::App* cmd, magtrack::cli::TrackConfig& cfg, std::string* format, Sources sources) {
  const bool source = sources == Sources::kAlsoASource;
  cmd->add_option("--scene", cfg.scene,
                  "Simulated scene: circle (paper Fig. 5), static, zsweep (Fig. 7), rotating (Fig. 6), fast-circle "
                  "(Fig. 5's circle at 2 turns/s), two-magnets, three-magnets (crossing paths, on their own arrays "
                  "unless --array)")
      ->check(CLI::IsMember({"circle", "static", "zsweep", "rotating", "fast-circle", "two-magnets", "three-magnets"}))
      ->capture_default_str();
  cmd->add_option("--magnets", cfg.magnets,
                  "Magnets to track, 1..4 (N > 1: the columns of magnet i are prefixed m<i>_, docs/cli.md)")
      ->check(CLI::Range(1, 4))
      ->capture_default_str();
  cmd->add_option("--rate", cfg.rate_hz, source ? "Simulated frame rate, Hz; with a source: the device's rate, time_s = seq / rate (default: host time)"
                                                : "Simulated frame rate, Hz")
      ->check(kRateHz)
      ->capture_default_str();
  cmd->add_option("--seed", cfg.seed, "Seed of the sensor errors, noise and transport (same seed, same output)")
      ->check(kCount)
      ->capture_default_str();
  cmd->add_option("--noise-uT", cfg.noise_ut, source ? "Sensor noise per axis, uT (simulated; with a source: the fit's noise model)"
                                                     : "Sensor noise per axis, uT (the simulation and the fit's noise model)")
      ->check(kNoiseUt)
      ->capture_default_str();
  cmd->add_option("--array", cfg.array_file,
                  source ? "Sensor array JSON file (docs/geometry.md); default: the recording's, else the paper 3+5 array"
                         : "Sensor array JSON file (docs/geometry.md); default: the paper 3+5 array")
      ->check(CLI::ExistingFile);
  if (format != nullptr)
    cmd->add_option("--format", *format, "Output format: csv or jsonl")
        ->check(CLI::IsMember({"csv", "jsonl"}))
        ->capture_default_str();
  cmd->add_flag("-q,--quiet", cfg.quiet, "No summary and no live line on stderr");
  cmd->add_flag("--no-timing", cfg.no_timing, "Omit the fit_us column (output then depends on the arguments only)");
  cmd->add_flag("--truth", cfg.truth, "Append the simulator's truth, the position error and the Cramer-Rao bound");
  cmd->add_flag("--realtime", cfg.realtime,
                source ? "Pace in wall-clock time: the simulated device at --rate, a recording by its times, raw bytes at --rate"
                       : "Pace the simulated device at --rate in wall-clock time");
  cmd->add_option("--corrupt", cfg.corrupt, "Probability per frame of one flipped bit on the wire (exercises the decoder)")
      ->check(kProbability)
      ->capture_default_str();
  cmd->add_option("--max-chi2", cfg.max_chi2_dof, "A fit with a larger chi2/dof is lost: re-run the cold start (0: the Tracker's chi-square test)")
      ->check(kChi2)
      ->capture_default_str();
}

template <typename F>
int run(F&& body) {
  try {
    return body();
  } catch (const magtrack::cli::UsageError& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", magtrack::cli::with_cli_flags(e.what()));
    return kExitUsage;
  } catch (const magtrack::cli::RuntimeFailure& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", magtrack::cli::with_cli_flags(e.what()));
    return kExitRuntime;
  } catch (const std::exception& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", magtrack::cli::with_cli_flags(e.what()));
    return kExitRuntime;
  }
}

// The exit code of the subcommand that ran (its callback sets it).
int g_exit_code = kExitUsage;

// The options of a tracking run, shared by `track` and `view` (everything but where rows go): the
// source or the simulation, the array, calibration, tracker, temperature, pacing and silence. frames:
// where --frames goes (its meaning depends on --simulate: see apply_tracking_options).
CLI::Option* add_tracking_options(CLI::App* cmd, magtrack::cli::TrackConfig& cfg, std::string* format,
                                  std::uint64_t& frames, const char* frames_help) {
  cmd->add_option("source", cfg.source, kSourceHelp);
  cmd->add_flag("--simulate", cfg.simulate,
                "Use the simulated array (sensor errors on), through the wire format and the frame decoder");
  CLI::Option* frames_opt = cmd->add_option("--frames", frames, frames_help)->check(kCount)->capture_default_str();
  add_sim_options(cmd, cfg, format, Sources::kAlsoASource);
  cmd->add_option("--calibration", cfg.calibration_file,
                  "Calibration file (docs/calibration.md), or sim:SEED (the simulated device's own); default: the recording's");
  cmd->add_option("--sensors", cfg.sensors, "K, sensors per frame of the source (default: the array's)")
      ->check(CLI::Range(1, 64));
  cmd->add_option("--temperature", cfg.temperature_c,
                  "The board's temperature, degC: checked against the calibration's (the 'recalibrate' alert); "
                  "simulated: the array runs at it while its calibration stays at the reference 25 C; "
                  "default for a device: the device's own reading")
      ->check(kTemperatureC);
  cmd->add_option("--temperature-interval", cfg.temperature_interval_s,
                  "Live device: ask its temperature every this many seconds while streaming (0: only at the start)")
      ->check(CLI::Range(0.0, 86400.0))
      ->capture_default_str();
  cmd->add_option("--speed", cfg.speed, "With --realtime on a recording: replay this many times faster")
      ->check(kSpeed)
      ->capture_default_str();
  add_silence_options(cmd, cfg.timeout_ms, cfg.silence_timeout_s);
  cmd->add_flag("--busy-poll", cfg.busy_poll,
                "Source: wait for bytes by spinning on non-blocking reads instead of sleeping (lowest latency; "
                "burns a whole CPU core while it runs; docs/cli.md, Speed)");
  cmd->add_option("--magnet", cfg.magnet,
                  "The fit's magnet model: dipole (a point dipole), sphere (exactly a dipole), or cylinder:D_mm,H_mm "
                  "(an axially magnetised cylinder, closed form); simulated: also the simulated magnet's")
      ->capture_default_str();
  cmd->add_option("--sim-magnet", cfg.sim_magnet,
                  "Simulated: the simulated magnet's model, when it differs from --magnet (e.g. cylinder:2,0.5 data "
                  "fitted as a dipole)");
  cmd->add_option("--filter", cfg.filter,
                  "Motion filter on the pose (one magnet): none, cv (constant-velocity Kalman) or ca (constant "
                  "acceleration); its estimate fills x_mm.. sz_mm and the moment, its prediction warm-starts the fit; "
                  "adds fit_x_mm.. and vx_mm_s.. (docs/cli.md, Motion filter)")
      ->check(CLI::IsMember({"none", "cv", "ca"}))
      ->capture_default_str();
  cmd->add_flag("--smooth{10}", cfg.smooth_lag,
                "Fixed-lag smoother (one magnet): --smooth (10 frames) or --smooth=N; rows come out N frames late "
                "with the smoothed pose (implies --filter cv unless --filter is given)");
  cmd->add_option("--max-clients", cfg.max_clients, "Live view: event streams served at once (more are refused)")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  return frames_opt;
}

// After parsing: with a source, --frames limits the poses (default: all), --rate is the device's,
// --noise-uT the model's.
void apply_tracking_options(CLI::App* cmd, const CLI::Option* frames_opt, magtrack::cli::TrackConfig& cfg,
                            std::uint64_t frames) {
  cfg.frames = frames;
  if (cfg.simulate) return;
  if (frames_opt->count() == 0) cfg.frames = 0;
  if (cmd->get_option("--rate")->count() != 0) cfg.source_rate_hz = cfg.rate_hz;
  if (cmd->get_option("--noise-uT")->count() != 0) cfg.noise_model_ut = cfg.noise_ut;
}

void register_track(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::TrackConfig track_cfg;
  static std::string track_format = "csv";
  static std::uint64_t track_frames = 1000;
  CLI::App* track = app.add_subcommand("track", "Track the magnet and write one pose per frame");
  CLI::Option* track_frames_opt = add_tracking_options(
      track, track_cfg, &track_format, track_frames,
      "Frames to simulate (0: until Ctrl-C); with a source: at most this many (default all)");
  track->add_flag("--force", track_cfg.force, "Replace the output file if it exists (never an input)");
  magtrack::cli::add_progress_options(track, track_cfg.progress,
                       "the progress through a file source (bytes read of its size; in place of the live line)");
  track->add_option("-o,--output", track_cfg.output, "Output file; - for stdout")->capture_default_str();
  track->add_option("--serve", track_cfg.serve,
                    "Also serve the live view and the pose stream at [HOST:]PORT while writing rows (HOST: 127.0.0.1 "
                    "unless given; PORT 0: any free one; docs/cli.md, Live view)");
  track->footer("Examples:\n  magtrack-cli track --simulate --scene circle --frames 2000 -o poses.csv\n"
                "  magtrack-cli track rec:session.mtrec -o poses.csv\n  cat capture.bin | magtrack-cli track - --rate 100\n"
                "  magtrack-cli track usb -o poses.csv --serve 8080\n");

  track->callback([track, track_frames_opt] {
    apply_tracking_options(track, track_frames_opt, track_cfg, track_frames);
    track_cfg.format = kFormats.at(track_format);
    g_exit_code = run([] { return magtrack::cli::run_track(track_cfg); });
  });
}

void register_view(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::TrackConfig view_cfg;
  static std::uint64_t view_frames = 0;
  static std::string view_host = "127.0.0.1";
  static int view_port = 7790;
  CLI::App* view = app.add_subcommand(
      "view", "Track and show the magnet (or --magnets N of them) live in a web browser; serve the poses to other "
              "programs (docs/cli.md, Live view)");
  CLI::Option* frames_opt = add_tracking_options(
      view, view_cfg, nullptr, view_frames,
      "Frames to simulate (0: until Ctrl-C); with a source: at most this many (default all)");
  view->add_option("--port", view_port, "TCP port to serve on (0: any free one; the URL is printed)")
      ->check(CLI::Range(0, 65535))
      ->capture_default_str();
  view->add_option("--host", view_host,
                   "Address to listen on: 127.0.0.1 (this machine only) unless given; 0.0.0.0 for every interface")
      ->capture_default_str();
  view->footer("Serves until Ctrl-C, also after the source has ended (the last pose stays on the page).\n"
               "Examples:\n  magtrack-cli view --simulate --realtime --port 8080\n"
               "  magtrack-cli view --simulate --scene two-magnets --magnets 2 --realtime --truth --port 8080\n"
               "  magtrack-cli view usb --calibration board.json --port 8080\n");

  view->callback([view, frames_opt] {
    apply_tracking_options(view, frames_opt, view_cfg, view_frames);
    const bool v6 = view_host.find(':') != std::string::npos && view_host.front() != '[';
    view_cfg.serve = fmt::format("{}{}{}:{}", v6 ? "[" : "", view_host, v6 ? "]" : "", view_port);
    g_exit_code = run([] { return magtrack::cli::run_view(view_cfg); });
  });
}

void register_record(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::RecordConfig record_cfg;
  CLI::App* record = app.add_subcommand("record", "Record a source (or the simulated array) to a recording file (docs/recording.md)");
  record->add_option("source", record_cfg.source, kSourceHelp);
  record->add_flag("--simulate", record_cfg.simulate, "Record the simulated array (the same device as track --simulate)");
  record->add_option("-o,--output", record_cfg.output, "The recording file to write")->required();
  record->add_flag("--force", record_cfg.force, "Replace the output file if it exists (never an input)");
  record->add_option("--frames", record_cfg.frames, "Stop after this many frames (0: at the end of the source, or Ctrl-C)")
      ->check(kCount)
      ->capture_default_str();
  record->add_option("--duration", record_cfg.duration_s, "Stop after this many seconds (0: no limit)")
      ->check(number_in(0.0, 1e7, false, "s"))
      ->capture_default_str();
  record->add_option("--scene", record_cfg.scene,
                     "Simulated scene: circle, static, zsweep, rotating, fast-circle, two-magnets, three-magnets (the "
                     "scenes of track --simulate; several magnets come with their own array, stored in the recording)")
      ->check(CLI::IsMember({"circle", "static", "zsweep", "rotating", "fast-circle", "two-magnets", "three-magnets"}))
      ->capture_default_str();
  record->add_option("--rate", record_cfg.rate_hz, "Simulated frame rate, Hz (raw byte sources: the pace of --realtime)")
      ->check(kRateHz)
      ->capture_default_str();
  record->add_option("--seed", record_cfg.seed, "Seed of the simulated device")->check(kCount)->capture_default_str();
  record->add_option("--noise-uT", record_cfg.noise_ut, "Simulated sensor noise per axis, uT")->check(kNoiseUt)->capture_default_str();
  record->add_option("--corrupt", record_cfg.corrupt, "Simulated: probability per frame of one flipped bit")
      ->check(kProbability)
      ->capture_default_str();
  record->add_flag("--realtime", record_cfg.realtime, "Pace in wall-clock time (the simulated device, or the source)");
  record->add_option("--array", record_cfg.array_file, "Sensor array JSON to store (default: the source's; simulated: the paper array)")
      ->check(CLI::ExistingFile);
  record->add_option("--calibration", record_cfg.calibration_file, "Calibration JSON file to store with the recording")
      ->check(CLI::ExistingFile);
  record->add_option("--device-id", record_cfg.device_id, "Device identity to store (default: what the source says)");
  record->add_option("--note", record_cfg.note, "Free text to store");
  record->add_option("--sensors", record_cfg.sensors, "K of the source's frames, for the frame count (default: inferred from the stream)")
      ->check(CLI::Range(1, 64));
  record->add_option("--flush-ms", record_cfg.flush_ms, "Longest time data waits in the buffer before it is written, ms")
      ->check(CLI::Range(1, 60000))
      ->capture_default_str();
  add_silence_options(record, record_cfg.timeout_ms, record_cfg.silence_timeout_s);
  record->add_flag("-q,--quiet", record_cfg.quiet, "No summary on stderr");
  magtrack::cli::add_progress_options(record, record_cfg.progress, "the progress (frames of --frames, else time of --duration)");
  record->footer("Examples:\n  magtrack-cli record --simulate --frames 10000 -o sim.mtrec\n"
                 "  magtrack-cli record file:capture.bin --device-id 'bench unit 3' -o capture.mtrec\n");

  record->callback([] { g_exit_code = run([] { return magtrack::cli::run_record(record_cfg); }); });
}

void register_replay(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::ReplayConfig replay_cfg;
  CLI::App* replay = app.add_subcommand("replay", "Re-emit a recording's raw bytes (bit-for-bit) and describe it");
  replay->add_option("recording", replay_cfg.recording, "The recording (FILE or rec:FILE)")->required();
  replay->add_flag("--force", replay_cfg.force, "Replace the output file if it exists (never an input)");
  replay->add_option("-o,--output", replay_cfg.output, "Where the bytes go; - for stdout")->capture_default_str();
  replay->add_flag("--info", replay_cfg.info, "Only describe the recording (header, content, damage); emit no bytes");
  replay->add_flag("--realtime", replay_cfg.realtime, "Emit the chunks at their recorded times");
  replay->add_option("--speed", replay_cfg.speed, "With --realtime: this many times faster")->check(kSpeed)->capture_default_str();
  replay->add_flag("-q,--quiet", replay_cfg.quiet, "No summary on stderr");
  replay->footer("Examples:\n  magtrack-cli replay session.mtrec -o session.bin\n  magtrack-cli replay --info session.mtrec\n");

  replay->callback([] { g_exit_code = run([] { return magtrack::cli::run_replay(replay_cfg); }); });
}

void register_stream(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::StreamConfig stream_cfg;
  static std::string stream_format = "csv";
  CLI::App* stream = app.add_subcommand("stream", "Write one row of raw counts (or calibrated field, uT) per frame");
  stream->add_option("source", stream_cfg.source, kSourceHelp)->required();
  stream->add_flag("--field", stream_cfg.field, "Field in uT in the array frame (calibrated) instead of raw counts");
  stream->add_option("--calibration", stream_cfg.calibration_file, "Calibration file, or sim:SEED (implies --field)");
  stream->add_option("--array", stream_cfg.array_file, "Sensor array JSON file (default: the recording's, else the paper array)")
      ->check(CLI::ExistingFile);
  stream->add_option("--sensors", stream_cfg.sensors, "K, sensors per frame (default: the array's)")->check(CLI::Range(1, 64));
  stream->add_option("--rate", stream_cfg.rate_hz, "The device's frame rate: time_s = seq / rate (default: host time)")->check(kRateHz);
  stream->add_flag("--realtime", stream_cfg.realtime, "Pace in wall-clock time (a recording by its times, raw bytes at --rate)");
  stream->add_option("--speed", stream_cfg.speed, "With --realtime on a recording: this many times faster")->check(kSpeed);
  stream->add_option("--frames", stream_cfg.frames, "At most this many rows (0: all)")->check(kCount);
  stream->add_option("--format", stream_format, "Output format: csv or jsonl")->check(CLI::IsMember({"csv", "jsonl"}))->capture_default_str();
  stream->add_flag("--force", stream_cfg.force, "Replace the output file if it exists (never an input)");
  stream->add_option("-o,--output", stream_cfg.output, "Output file; - for stdout")->capture_default_str();
  add_silence_options(stream, stream_cfg.timeout_ms, stream_cfg.silence_timeout_s);
  stream->add_flag("-q,--quiet", stream_cfg.quiet, "No summary on stderr");

  stream->callback([] {
    stream_cfg.format = kFormats.at(stream_format);
    g_exit_code = run([] { return magtrack::cli::run_stream(stream_cfg); });
  });
}

void register_demo(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::TrackConfig demo_cfg;
  static std::string demo_format = "csv";
  demo_cfg.output = "demo.csv";
  CLI::App* demo = app.add_subcommand(
      "demo", "Same as 'track --simulate --frames 2000 --scene circle -o demo.csv', with the summary");
  demo->add_flag("--force", demo_cfg.force, "Replace the output file if it exists (never an input)");
  demo->add_option("-o,--output", demo_cfg.output, "Output file; - for stdout")->capture_default_str();
  add_sim_options(demo, demo_cfg, &demo_format, Sources::kSimulatedOnly);

  demo->callback([] {
    demo_cfg.simulate = true;
    demo_cfg.frames = 2000;
    demo_cfg.format = kFormats.at(demo_format);
    g_exit_code = run([] { return magtrack::cli::run_track(demo_cfg); });
  });
}

void register_plan(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::PlanConfig plan_cfg;
  static std::string plan_format = "table";
  CLI::App* plan = app.add_subcommand(
      "plan", "Map the Cramer-Rao position precision of an array over a box of magnet positions (no device)");
  plan->add_option("--array", plan_cfg.array_file, "Sensor array JSON file (docs/geometry.md); default: the paper 3+5 array")
      ->check(CLI::ExistingFile);
  plan->add_option("--x-mm", plan_cfg.x_mm, "Magnet x levels, mm: START:END:STEP (ends included) or one value")
      ->capture_default_str();
  plan->add_option("--y-mm", plan_cfg.y_mm, "Magnet y levels, mm")->capture_default_str();
  plan->add_option("--z-mm", plan_cfg.z_mm, "Magnet z levels, mm (one table per level)")->capture_default_str();
  plan->add_option("--moment-Am2", plan_cfg.moment_am2, "Magnet moment |m|, A m^2 (default: the paper's 2 x 0.5 mm NdFeB disc)")
      ->check(number_in(0.0, 1000.0, true, "A m^2"))
      ->capture_default_str();
  plan->add_option("--noise-uT", plan_cfg.noise_ut, "Sensor noise per axis, uT")->check(number_in(0.0, 1000.0, true, "uT"))->capture_default_str();
  plan->add_option("--b0-uT", plan_cfg.b0_ut, "Ambient (background) field X,Y,Z in the array frame, uT")
      ->capture_default_str();
  plan->add_option("--params", plan_cfg.params,
                   "Fit model: 9 (free moment and background), 8 (|m| known), 7 (|m| and |B0| known)")
      ->check(CLI::IsMember({9, 8, 7}))
      ->capture_default_str();
  plan->add_option("--format", plan_format, "Output format: table, csv, jsonl or svg (a heat map per z level)")
      ->check(CLI::IsMember({"table", "csv", "jsonl", "svg"}))
      ->capture_default_str();
  plan->add_flag("--force", plan_cfg.force, "Replace the output file if it exists (never an input)");
  plan->add_option("-o,--output", plan_cfg.output, "Output file; - for stdout")->capture_default_str();
  plan->footer("Example: magtrack-cli plan --z-mm 20:40:5 --noise-uT 0.15 --params 8\n");

  plan->callback([] {
    const std::map<std::string, magtrack::cli::PlanFormat> formats{{"table", magtrack::cli::PlanFormat::kTable},
                                                                   {"csv", magtrack::cli::PlanFormat::kCsv},
                                                                   {"jsonl", magtrack::cli::PlanFormat::kJsonl},
                                                                   {"svg", magtrack::cli::PlanFormat::kSvg}};
    plan_cfg.format = formats.at(plan_format);
    g_exit_code = run([] { return magtrack::cli::run_plan(plan_cfg); });
  });
}

void register_plot(CLI::App& app) {
  // The option structs live as long as the program (the callback runs after parsing).
  static magtrack::cli::PlotConfig plot_cfg;
  static std::string plot_format = "auto";
  CLI::App* plot = app.add_subcommand(
      "plot", "Draw a run from track's rows: position, xy trail, chi2/dof and status, |m|, B0, error vs Cramer-Rao bound");
  plot->add_option("input", plot_cfg.input, "The rows of magtrack-cli track (CSV or JSONL)")->required();
  plot->add_option("-o,--output", plot_cfg.output, "Output file (.svg, or .html: a page with the SVG inline); - for stdout")
      ->capture_default_str();
  plot->add_option("--format", plot_format, "svg, html, or auto (by the output's extension; stdout: svg)")
      ->check(CLI::IsMember({"auto", "svg", "html"}))
      ->capture_default_str();
  plot->add_option("--title", plot_cfg.title, "Title of the picture (default: magtrack run: FILE)");
  plot->add_flag("--force", plot_cfg.force, "Replace the output file if it exists (never the input)");
  plot->footer("Example:\n  magtrack-cli track --simulate --truth --frames 500 -o poses.csv\n"
               "  magtrack-cli plot poses.csv -o run.svg\n");
  plot->callback([] {
    const std::map<std::string, magtrack::cli::PlotFormat> formats{{"auto", magtrack::cli::PlotFormat::kAuto},
                                                                   {"svg", magtrack::cli::PlotFormat::kSvg},
                                                                   {"html", magtrack::cli::PlotFormat::kHtml}};
    plot_cfg.format = formats.at(plot_format);
    g_exit_code = run([] { return magtrack::cli::run_plot(plot_cfg); });
  });
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"magtrack-cli: track a permanent magnet with a magnetometer array", "magtrack-cli"};
  app.set_version_flag("--version", std::string("magtrack-cli ") + magtrack::library_version());
  app.require_subcommand(1);
  app.footer("Exit codes: 0 ok, 1 runtime failure, 2 usage error or bad input. Documentation: docs/cli.md\n");

  register_track(app);
  register_view(app);
  register_record(app);
  register_replay(app);
  register_stream(app);
  register_demo(app);
  register_plan(app);
  register_plot(app);
  magtrack::cli::register_device_commands(app);  // list, info, download, acquire, config
  magtrack::tools::refuse_non_finite_numbers(app);

  // CLI11 reports an unknown first word only as "A subcommand is required"; name it instead.
  if (argc > 1 && argv[1][0] != '-') {
    std::string names;
    bool known = false;
    for (const CLI::App* sub : app.get_subcommands([](CLI::App*) { return true; })) {
      known = known || sub->get_name() == argv[1];
      names += (names.empty() ? "" : ", ") + sub->get_name();
    }
    if (!known) {
      fmt::print(stderr, "magtrack-cli: error: '{}' is no subcommand; use one of: {} (see magtrack-cli --help)\n",
                 argv[1], names);
      return kExitUsage;
    }
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);  // prints help/version (rc 0) or the error and a hint
    return rc == 0 ? kExitOk : kExitUsage;
  }

  return g_exit_code;
}
