#include "track.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <deque>
#include <memory>
#include <optional>
#include <thread>
#include <sys/stat.h>
#include <unistd.h>
#include <vector>

#include <magtrack/error.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/geometry.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/tracker.hpp>
#include <magtrack/wire.hpp>

#include "exact_calibration.hpp"
#include "live_device.hpp"
#include "pipeline.hpp"
#include "read_loop.hpp"
#include "sim_wire.hpp"
#include "source.hpp"

namespace magtrack::cli {
namespace {

volatile std::sig_atomic_t g_stop = 0;
extern "C" void on_sigint(int) { g_stop = 1; }

// SIGINT stops the loop (the summary is still printed) while the object lives.
class InterruptScope {
 public:
  InterruptScope() {
    g_stop = 0;
    previous_ = std::signal(SIGINT, on_sigint);
  }
  ~InterruptScope() { std::signal(SIGINT, previous_); }
  InterruptScope(const InterruptScope&) = delete;
  InterruptScope& operator=(const InterruptScope&) = delete;

 private:
  void (*previous_)(int) = nullptr;
};

struct Truth {
  std::uint64_t sequence = 0;
  sim::SceneState state;
};

class TruthQueue final : public TruthSource {
 public:
  void push(std::uint64_t sequence, sim::SceneState state) { q_.push_back({sequence, std::move(state)}); }
  const sim::SceneState* truth(std::uint64_t sequence) override {
    while (!q_.empty() && q_.front().sequence < sequence) q_.pop_front();
    return (!q_.empty() && q_.front().sequence == sequence) ? &q_.front().state : nullptr;
  }

 private:
  std::deque<Truth> q_;
};

TrackerOptions tracker_options(double noise_sigma, double max_chi2, std::size_t k) {
  // Tracker: 9-parameter DipoleFit (one dipole, moment and background free), warm start, grid cold start
  // over the working volume above the array (TrackerOptions' default box).
  TrackerOptions topt;
  topt.fit.noise_sigma = noise_sigma;
  topt.max_chi2_per_dof = max_chi2;  // 0: the Tracker's chi-square quantile test
  std::string why;
  if (!topt.IsValid(k, &why)) throw UsageError(fmt::format("tracker options: {}", why));
  return topt;
}

DecoderOptions decoder_options(const SensorArray& array, std::size_t frame_sensors) {
  DecoderOptions dopt;
  if (frame_sensors == 0 || frame_sensors == array.size()) {
    dopt.sensors = array.size();
    for (const SensorPlacement& s : array.sensors) dopt.sensor_map |= SensorMap{1} << static_cast<unsigned>(s.id);
  } else {
    dopt.sensors = frame_sensors;  // columns are slots 0..K-1
  }
  return dopt;
}

void print_common_summary(const FrameDecoder& decoder, const PosePipeline& p, std::size_t k, double max_chi2) {
  const DecoderCounters& c = decoder.counters();
  fmt::print(stderr, "  decoder   {} frames decoded, {} rejected ({} length, {} range, {} check), {} missing in {} gaps; "
             "{} bytes\n",
             c.frames_accepted, c.frames_rejected(), c.rejected_wrong_length, c.rejected_word_out_of_range,
             c.rejected_bad_check, c.frames_missing, c.gaps, c.bytes_fed);
  fmt::print(stderr, "  sensors   {} of {} sensor readings excluded (saturated or missing)\n", p.stats().excluded_readings,
             p.stats().rows * k);
  const TrackerCounters& tc = p.tracker().counters();
  fmt::print(stderr, "  fits      {} converged ({} warm, {} after a cold start), {} lost, {} magnet absent, {} invalid "
             "frames; {} cold starts, chi2/dof limit {}\n",
             tc.tracked + tc.reacquired, tc.tracked, tc.reacquired, tc.losses, tc.absent, tc.invalid, tc.cold_starts,
             max_chi2 > 0.0 ? fmt::format("{}", max_chi2) : std::string("chi-square test"));
}

void print_timing(const PosePipeline& p, double wall_s) {
  const TimeHistogram& h = p.stats().fit_us;
  const double rows = static_cast<double>(p.stats().rows);
  const double fit_s = h.sum() * 1e-6;
  fmt::print(stderr, "  fit time  median {:.1f} us, p99 {:.1f} us; {:.2f} s wall, {:.0f} frames/s ({:.0f} % of it fitting, "
             "{:.2f} us per frame for the rest)\n",
             h.quantile(0.5), h.quantile(0.99), wall_s, wall_s > 0.0 ? rows / wall_s : 0.0,
             wall_s > 0.0 ? 100.0 * fit_s / wall_s : 0.0, rows > 0.0 ? (wall_s - fit_s) / rows * 1e6 : 0.0);
}

bool stdin_is_regular_file() {
  struct stat st {};
  return ::fstat(STDIN_FILENO, &st) == 0 && S_ISREG(st.st_mode);
}

bool live_view_wanted(bool quiet, bool to_stdout) {
  return !quiet && isatty(STDERR_FILENO) != 0 && !(to_stdout && isatty(STDOUT_FILENO) != 0);
}

// --- track --simulate ----------------------------------------------------------------------------
int run_simulated(const TrackConfig& cfg) {
  if (!(cfg.rate_hz > 0.0) || !std::isfinite(cfg.rate_hz))
    throw UsageError(fmt::format("--rate {}: must be a positive number of frames per second", cfg.rate_hz));
  if (!(cfg.noise_ut >= 0.0) || !std::isfinite(cfg.noise_ut))
    throw UsageError(fmt::format("--noise-uT {}: must be zero or a positive number", cfg.noise_ut));
  if (!(cfg.corrupt >= 0.0 && cfg.corrupt <= 1.0))
    throw UsageError(fmt::format("--corrupt {}: must be a probability in [0, 1]", cfg.corrupt));

  const SensorArray geometry = load_array(cfg.array_file);
  const std::size_t k = geometry.size();
  SimulatedWire wire(geometry, cfg.scene, cfg.seed, cfg.noise_ut, cfg.rate_hz, cfg.corrupt, cfg.temperature_c);

  // Fit noise model: the sensor noise plus the quantisation step (1 LSB, uniform: LSB / sqrt 12).
  const double lsb = 1.0 / wire.array().lsb_per_tesla();
  const TrackerOptions topt =
      tracker_options(std::sqrt(std::pow(cfg.noise_ut * 1e-6, 2) + lsb * lsb / 12.0), cfg.max_chi2_dof, k);

  // The receiver: K and the sensor map are what the device would report on connect.
  DecoderOptions dopt = decoder_options(geometry, 0);
  dopt.aligned_start = true;  // the simulated stream starts at a frame boundary
  FrameDecoder decoder(dopt);

  OutputFile output(cfg.output);
  RowWriter writer(output.get(), cfg.format, pose_columns(cfg.no_timing, cfg.truth));
  TruthQueue truths;
  PipelineOptions popt;
  popt.no_timing = cfg.no_timing;
  popt.truth = cfg.truth;
  popt.rate_hz = cfg.rate_hz;
  popt.temperature_c = std::isfinite(cfg.temperature_c) ? cfg.temperature_c : wire.array().temperature_c;
  // The calibration was taken at the reference temperature; the board may run at another (--temperature).
  PosePipeline pipeline(geometry, exact_calibration(wire.array_at_reference()), topt, writer, popt, &truths);
  const TemperatureCheck temperature = check_temperature(pipeline.calibration(), popt.temperature_c);
  if (temperature.recalibrate()) {
    pipeline.set_alert("RECALIBRATE");
    if (!cfg.quiet) fmt::print(stderr, "magtrack-cli: warning: {}\n", temperature.message());
  }
  LiveLine live(live_view_wanted(cfg.quiet, output.is_stdout()));
  pipeline.set_live(&live, &decoder);

  // The byte stream reaches the decoder in chunks of 1..128 bytes (like USB packets and partial reads);
  // the decoder's output does not depend on the chunking.
  auto feed = [&](std::span<const std::uint8_t> chunk) { decoder.feed(chunk, pipeline); };
  InterruptScope interrupt;
  const auto wall_start = std::chrono::steady_clock::now();
  for (std::uint64_t i = 0; (cfg.frames == 0 || i < cfg.frames) && g_stop == 0; ++i) {
    if (cfg.realtime)
      std::this_thread::sleep_until(wall_start + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                                     std::chrono::duration<double>(static_cast<double>(i) / cfg.rate_hz)));
    sim::SyntheticFrame f = wire.next_frame();
    truths.push(f.sequence, std::move(f.state));
    wire.take_chunks(feed);
    if (cfg.realtime) writer.flush();
  }
  wire.take_chunks(feed, /*all=*/true);
  live.clear();
  writer.flush();
  output.finish();

  if (!cfg.quiet) {
    const PipelineStats& s = pipeline.stats();
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
    const double nan = std::nan("");
    const double rms = s.error_count > 0 ? std::sqrt(s.sq_error_sum / static_cast<double>(s.error_count)) : nan;
    const double crb = s.crb_count > 0 ? s.crb_sum / static_cast<double>(s.crb_count) : nan;
    fmt::print(stderr, "magtrack-cli track --simulate: scene {}, {} frames at {} Hz, array '{}' ({} sensors), seed {}, "
               "noise {} uT{}\n",
               cfg.scene, s.rows, cfg.rate_hz, geometry.name, k, cfg.seed, cfg.noise_ut,
               g_stop != 0 ? " (interrupted)" : "");
    print_common_summary(decoder, pipeline, k, cfg.max_chi2_dof);
    fmt::print(stderr, "  position  RMS error {:.4f} mm vs the simulator's truth; mean Cramer-Rao bound {:.4f} mm "
               "(ratio {:.2f})\n",
               rms, crb, rms / crb);
    print_timing(pipeline, wall);
    fmt::print(stderr, "  temp      {}\n", temperature.message());
    if (!output.is_stdout()) fmt::print(stderr, "  output    {} rows -> {}\n", s.rows, cfg.output);
  }
  return 0;
}

// --- track SOURCE --------------------------------------------------------------------------------
int run_from_source(const TrackConfig& cfg) {
  if (cfg.corrupt != 0.0 || cfg.truth)
    throw UsageError("--corrupt and --truth need --simulate (a recorded or live source has no truth)");
  if (cfg.sensors > wire::kMaxSensors)
    throw UsageError(fmt::format("--sensors {}: the wire format carries 1..{} sensors", cfg.sensors, wire::kMaxSensors));
  SourceOptions so;
  so.realtime = cfg.realtime;
  so.rate_hz = cfg.source_rate_hz;
  so.speed = cfg.speed;
  Source src = open_source(cfg.source, so);
  std::string array_origin, calibration_origin;
  const SensorArray array = choose_array(cfg.array_file, src.recording, &array_origin);
  const std::size_t k = array.size();
  if (k > wire::kMaxSensors)
    throw UsageError(fmt::format("the array has {} sensors, the wire format carries at most {}", k, wire::kMaxSensors));
  bool nominal = false;
  Calibration calibration = choose_calibration(cfg.calibration_file, src.recording, array, &calibration_origin, &nominal);
  if (calibration.size() != k)
    throw UsageError(fmt::format("the calibration has {} sensors, the array {}; give the matching --array or --calibration",
                                 calibration.size(), k));

  // Fit noise model: the given sigma, else the paper sensor's 0.15 uT, plus the quantisation step.
  const double lsb_t = 1e-6 / calibration.lsb_per_ut;
  const double sigma_t = (cfg.noise_model_ut > 0.0 ? cfg.noise_model_ut : 0.15) * 1e-6;
  const TrackerOptions topt = tracker_options(std::sqrt(sigma_t * sigma_t + lsb_t * lsb_t / 12.0), cfg.max_chi2_dof, k);

  // A live device: K, map and temperature are the device's (checked against the array and calibration).
  DecoderOptions dopt = decoder_options(array, cfg.sensors);
  dopt.aligned_start = src.starts_at_frame;
  double temperature_c = cfg.temperature_c;
  const bool watch_device = src.device != nullptr && !std::isfinite(cfg.temperature_c);
  if (src.device != nullptr) {
    dopt = device_decoder_options(src.device->sensor_map(), array, calibration, cfg.sensors);
    if (watch_device && src.device->start_temperature_c()) temperature_c = *src.device->start_temperature_c();
  }
  FrameDecoder decoder(dopt);
  OutputFile output(cfg.output);
  RowWriter writer(output.get(), cfg.format, pose_columns(cfg.no_timing, false));
  PipelineOptions popt;
  popt.no_timing = cfg.no_timing;
  popt.rate_hz = cfg.source_rate_hz;
  popt.max_rows = cfg.frames;
  popt.temperature_c = temperature_c;
  PosePipeline pipeline(array, std::move(calibration), topt, writer, popt);
  TemperatureCheck temperature = check_temperature(pipeline.calibration(), temperature_c);
  if (temperature.recalibrate()) {
    pipeline.set_alert("RECALIBRATE");
    if (!cfg.quiet) fmt::print(stderr, "magtrack-cli: warning: {}\n", temperature.message());
  }
  std::optional<TemperatureWatch> watch;
  if (watch_device)
    watch.emplace(*src.device, pipeline.calibration(),
                  std::chrono::milliseconds(std::llround(cfg.temperature_interval_s * 1000.0)));
  LiveLine live(live_view_wanted(cfg.quiet, output.is_stdout()));
  pipeline.set_live(&live, &decoder);
  if (nominal && !cfg.quiet)
    fmt::print(stderr, "magtrack-cli: warning: no calibration for {}; using a {}\n", src.spec, calibration_origin);

  // Rows go out after every read when someone may be waiting for them (a device, a paced replay, a pipe
  // on stdin); a file, also one redirected to stdin, is read and written in large blocks.
  ReadLoopOptions ro;
  ro.flush_each_read = src.live || cfg.realtime || (src.spec == "-" && !stdin_is_regular_file());
  ro.buffer_bytes = ro.flush_each_read ? 4096 : 256 * 1024;
  ro.busy_poll = cfg.busy_poll;
  ReadLoop loop(*src.transport, decoder, ro);
  InterruptScope interrupt;
  const auto wall_start = std::chrono::steady_clock::now();
  // A live device's temperature is asked every few seconds; the check runs once per new reading (poll()
  // only compares the clock otherwise).
  auto check_temperature_now = [&] {
    if (!watch || !watch->poll(std::chrono::steady_clock::now())) return;
    const bool was = temperature.recalibrate();
    temperature = watch->check();
    if (temperature.recalibrate() == was) return;
    pipeline.set_alert(temperature.recalibrate() ? "RECALIBRATE" : "");
    if (!cfg.quiet && temperature.recalibrate()) {
      live.clear();
      fmt::print(stderr, "magtrack-cli: warning: {}\n", temperature.message());
    }
  };
  const ReadStatus last = loop.run(pipeline, &writer, [&] {
    check_temperature_now();
    return g_stop != 0 || pipeline.done();
  });
  live.clear();
  writer.flush();
  output.finish();
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();

  const PipelineStats& s = pipeline.stats();
  if (!cfg.quiet) {
    fmt::print(stderr, "magtrack-cli track {}: {} frames, array '{}' ({} sensors, {}), calibration: {}{}\n", src.spec,
               s.rows, array.name, k, array_origin, calibration_origin, g_stop != 0 ? " (interrupted)" : "");
    if (src.recording != nullptr)
      fmt::print(stderr, "  source    recording of '{}' via {}; {}\n",
                 src.recording->device_id.empty() ? std::string("unknown device") : src.recording->device_id,
                 src.recording->transport.empty() ? std::string("?") : src.recording->transport,
                 src.reader->stats().describe());
    else
      fmt::print(stderr, "  source    {}: {} bytes\n", src.transport->description(), src.transport->counters().bytes_read);
    if (cfg.busy_poll)
      fmt::print(stderr, "  reading   busy poll: {} reads brought bytes, {} found none\n", loop.stats().reads,
                 loop.stats().empty_reads);
    print_common_summary(decoder, pipeline, k, cfg.max_chi2_dof);
    print_timing(pipeline, wall);
    fmt::print(stderr, "  temp      {}{}\n", temperature.message(), watch ? "; " + watch->describe() : std::string());
    if (!output.is_stdout()) fmt::print(stderr, "  output    {} rows -> {}\n", s.rows, cfg.output);
  }
  if (last == ReadStatus::kDisconnected)
    throw RuntimeFailure(fmt::format("{}: the source failed mid-stream; the {} rows before it were written",
                                     src.transport->description(), s.rows));
  const DecoderCounters& c = decoder.counters();
  if (c.frames_accepted == 0 && c.bytes_fed > 0) {
    std::string hint;
    const std::uint64_t run = s.reject_spacing;
    if (c.rejected_wrong_length > 0 && run >= 11 && (run - 5) % 6 == 0 && (run - 5) / 6 != decoder.sensors())
      hint = fmt::format("; its runs are {} bytes long, frames of K = {} sensors, but K = {} was expected (--array or "
                         "--sensors)",
                         run, (run - 5) / 6, decoder.sensors());
    else
      hint = "; is it a stream of binary frames (docs/protocol.md)? a recording is read with rec:FILE";
    throw UsageError(fmt::format("{}: no frame could be decoded from {} bytes ({} runs rejected){}", src.spec, c.bytes_fed,
                                 c.frames_rejected(), hint));
  }
  return 0;
}

}  // namespace

int run_track(const TrackConfig& cfg) {
  if (cfg.simulate) {
    if (!cfg.source.empty())
      throw UsageError(fmt::format("--simulate and a source ('{}') exclude each other; give one", cfg.source));
    if (cfg.busy_poll)
      throw UsageError("--busy-poll applies to a source (a device, a pipe on stdin); --simulate reads no transport");
    return run_simulated(cfg);
  }
  if (cfg.source.empty())
    throw UsageError("track: give a source (rec:FILE, file:FILE, - for stdin, a device) or --simulate; "
                     "see magtrack-cli track --help");
  return run_from_source(cfg);
}

SensorArray load_array(const std::string& file) {
  if (file.empty()) return SensorArray::paper_3_plus_5();
  try {
    return SensorArray::load(file);
  } catch (const Error& e) {
    throw UsageError(fmt::format("--array: {}\n(the file format is described in docs/geometry.md; "
                                 "examples/paper-3x5.json is an example)",
                                 e.what()));
  }
}

}  // namespace magtrack::cli
