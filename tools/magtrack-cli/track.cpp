#include "track.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>
#include <sys/stat.h>
#include <unistd.h>

#include <magtrack/error.hpp>
#include <magtrack/files.hpp>
#include <magtrack/pose_output.hpp>
#include <magtrack/recording.hpp>
#include <magtrack/session.hpp>
#include <magtrack/source.hpp>

#include "live_line.hpp"
#include "serve.hpp"

namespace magtrack::cli {
namespace {

std::atomic<Session*> g_session{nullptr};
volatile std::sig_atomic_t g_interrupted = 0;
extern "C" void on_sigint(int) {
  g_interrupted = 1;
  if (Session* s = g_session.load()) s->stop();
}

bool stdin_is_regular_file() {
  struct stat st {};
  return ::fstat(STDIN_FILENO, &st) == 0 && S_ISREG(st.st_mode);
}

bool live_view_wanted(bool quiet, bool to_stdout) {
  return !quiet && isatty(STDERR_FILENO) != 0 && !(to_stdout && isatty(STDOUT_FILENO) != 0);
}

// The size of a source that is a file read as fast as it goes (rec:, file:, a plain path, stdin
// redirected from a file), for the progress line; 0 for the others (a device, a pipe, the simulation, a
// paced replay), which show the live line instead.
std::uint64_t file_source_bytes(const TrackConfig& cfg, const Session& s) {
  if (cfg.simulate || cfg.realtime || s.source().live) return 0;
  struct stat st {};
  if (s.source().spec == "-") return ::fstat(STDIN_FILENO, &st) == 0 && S_ISREG(st.st_mode) ? static_cast<std::uint64_t>(st.st_size) : 0;
  const std::vector<std::filesystem::path> files = files_read_by_source(s.source().spec);
  if (files.size() != 1 || ::stat(files[0].c_str(), &st) != 0 || !S_ISREG(st.st_mode)) return 0;
  return static_cast<std::uint64_t>(st.st_size);
}

// The bytes of the file source read so far (a recording's reader counts its file bytes, header included).
std::uint64_t source_bytes_read(const Session& s) {
  if (s.source().reader != nullptr) return s.source().reader->stats().file_bytes;
  return s.source().transport->counters().bytes_read;
}

MagnetModel magnet_model(const std::string& option, const std::string& text) {
  MagnetModel m;
  std::string why;
  if (!parse_magnet_model(text, &m, &why)) throw UsageError(fmt::format("{} {}", option, why));
  return m;
}

MotionFilterOptions motion_options(const TrackConfig& cfg) {
  MotionFilterOptions m;
  if (!parse_motion_model(cfg.filter, &m.model))
    throw UsageError(fmt::format("--filter {}: unknown; use none, cv or ca", cfg.filter));
  if (cfg.smooth_lag < 0 || cfg.smooth_lag > MotionFilterOptions::kMaxSmootherLag)
    throw UsageError(fmt::format("--smooth={}: the lag must be 1 to {} frames", cfg.smooth_lag,
                                 MotionFilterOptions::kMaxSmootherLag));
  m.smoother_lag = cfg.smooth_lag;
  if (cfg.smooth_lag > 0 && m.model == MotionModel::kNone) m.model = MotionModel::kConstantVelocity;
  return m;
}

SessionOptions session_options(const TrackConfig& cfg) {
  SessionOptions o;
  const MagnetModel magnet = magnet_model("--magnet", cfg.magnet);
  o.magnet_models = {magnet};
  o.motion = motion_options(cfg);
  if (cfg.simulate) {
    o.simulation = simulation_of(cfg);
    o.simulation->temperature_c = cfg.temperature_c;
    o.simulation->magnet = cfg.sim_magnet.empty() ? magnet : magnet_model("--sim-magnet", cfg.sim_magnet);
  } else {
    o.source = cfg.source;
    o.frame_rate_hz = cfg.source_rate_hz;
    o.max_frames = cfg.frames;
    o.noise_model_ut = cfg.noise_model_ut;
    o.temperature_c = cfg.temperature_c;
    o.temperature_interval_s = cfg.temperature_interval_s;
    o.num_sensors = cfg.sensors;
    o.busy_poll = cfg.busy_poll;
    o.speed = cfg.speed;
    o.silence_warning_s = cfg.timeout_ms * 1e-3;
    o.silence_timeout_s = cfg.silence_timeout_s;
  }
  o.array_file = cfg.array_file;
  o.calibration_file = cfg.calibration_file;
  o.realtime = cfg.realtime;
  o.max_chi2_dof = cfg.max_chi2_dof;
  o.magnets = cfg.magnets;
  o.fit_timing = true;  // the summary's fit times
  return o;
}

void check_config(const TrackConfig& cfg) {
  if (cfg.magnets > 1 && (cfg.filter != "none" || cfg.smooth_lag != 0))
    throw UsageError(fmt::format("--filter/--smooth: the motion filter follows one magnet; not with --magnets {}", cfg.magnets));
  if (cfg.simulate) {
    if (!cfg.source.empty())
      throw UsageError(fmt::format("--simulate and a source ('{}') exclude each other; give one", cfg.source));
    if (cfg.busy_poll)
      throw UsageError("--busy-poll applies to a source (a device, a pipe on stdin); --simulate reads no transport");
    return;
  }
  if (cfg.source.empty())
    throw UsageError("track: give a source (rec:FILE, file:FILE, - for stdin, a device) or --simulate; "
                     "see magtrack-cli track --help");
  if (cfg.corrupt != 0.0 || cfg.truth)
    throw UsageError("--corrupt and --truth need --simulate (a recorded or live source has no truth)");
  if (!cfg.sim_magnet.empty()) throw UsageError("--sim-magnet needs --simulate (it is the simulated magnet's shape)");
}

void print_common_summary(const Session& s, double max_chi2) {
  const DecoderCounters& c = s.decoder_counters();
  fmt::print(stderr, "  decoder   {} frames decoded, {} rejected ({} length, {} range, {} check), {} missing in {} gaps; "
             "{} bytes\n",
             c.frames_accepted, c.frames_rejected(), c.rejected_wrong_length, c.rejected_word_out_of_range,
             c.rejected_bad_check, c.frames_missing, c.gaps, c.bytes_fed);
  fmt::print(stderr, "  sensors   {} of {} sensor readings excluded (saturated or missing)\n", s.counters().excluded_readings,
             s.counters().frames * s.array().size());
  const std::string limit = max_chi2 > 0.0 ? fmt::format("{}", max_chi2) : std::string("chi-square test");
  if (const MultiTracker* m = s.multi_tracker()) {
    const MultiTrackerCounters& mc = m->counters();
    fmt::print(stderr, "  fits      {} frames converged ({} warm, {} after a cold start or with a magnet added), {} lost, "
               "{} with no magnet, {} invalid; {} cold starts, magnets added {} times and dropped {} times, chi2/dof "
               "limit {}\n",
               mc.tracked + mc.reacquired, mc.tracked, mc.reacquired, mc.losses, mc.absent, mc.invalid, mc.cold_starts,
               mc.magnets_added, mc.magnets_dropped,
               m->options().tracker.max_chi2_per_dof > 0.0 ? limit : std::string("chi-square test"));
    return;
  }
  const TrackerCounters& tc = s.tracker()->counters();
  fmt::print(stderr, "  fits      {} converged ({} warm, {} after a cold start), {} lost, {} magnet absent, {} invalid "
             "frames; {} cold starts, chi2/dof limit {}\n",
             tc.tracked + tc.reacquired, tc.tracked, tc.reacquired, tc.losses, tc.absent, tc.invalid, tc.cold_starts,
             limit);
  const TrackerOptions& to = s.tracker()->options();
  if (!to.fit.magnets.empty() && to.fit.magnets.front().shape != MagnetModel::Shape::kPointDipole)
    fmt::print(stderr, "  magnet    fitted as {}\n", to.fit.magnets.front().describe());
  if (to.motion.model != MotionModel::kNone) {
    const MotionFilterCounters& mc = s.tracker()->motion_filter().counters();
    fmt::print(stderr, "  filter    {} Kalman filter{}: {} fits, {} (re)starts ({} by the innovation gate)\n",
               to_string(to.motion.model),
               to.motion.smoother_lag > 0 ? fmt::format(", fixed-lag smoother of {} frames", to.motion.smoother_lag)
                                          : std::string(),
               mc.updates, mc.restarts, mc.gated);
  }
}

// wall_s: the run's wall time. A source that sets the pace (a device, stdin, --realtime) is waited for;
// that time (counters().wait_ns) is neither fitting nor "the rest", so both are shares of the time worked.
void print_timing(const Session& s, double wall_s) {
  const TimeHistogram& h = s.counters().fit_us;
  const double rows = static_cast<double>(s.counters().frames);
  const double fit_s = h.sum() * 1e-6;
  const double wait_s = static_cast<double>(s.counters().wait_ns) * 1e-9;
  const double work_s = std::max(wall_s - wait_s, 0.0);
  const std::string waited =
      wait_s > 0.0 ? fmt::format("; {:.2f} s waiting for the source, {:.2f} s working", wait_s, work_s) : std::string();
  fmt::print(stderr, "  fit time  median {:.1f} us, p99 {:.1f} us; {:.2f} s wall, {:.0f} frames/s{} ({:.0f} % of it fitting, "
             "{:.2f} us per frame for the rest)\n",
             h.quantile(0.5), h.quantile(0.99), wall_s, wall_s > 0.0 ? rows / wall_s : 0.0, waited,
             work_s > 0.0 ? 100.0 * fit_s / work_s : 0.0, rows > 0.0 ? std::max(work_s - fit_s, 0.0) / rows * 1e6 : 0.0);
}

void print_simulated_summary(const TrackConfig& cfg, const Session& s, double wall_s) {
  const SessionCounters& c = s.counters();
  const double nan = std::nan("");
  const double rms = c.error_count > 0 ? std::sqrt(c.squared_error_sum_mm2 / static_cast<double>(c.error_count)) : nan;
  const double crb = c.bound_count > 0 ? c.bound_sum_mm / static_cast<double>(c.bound_count) : nan;
  fmt::print(stderr, "magtrack-cli {} --simulate: scene {}, {} frames at {} Hz, array '{}' ({} sensors), seed {}, "
             "noise {} uT{}\n",
             cfg.serve_after_end ? "view" : "track", cfg.scene, c.frames, cfg.rate_hz, printable(s.array().name), s.array().size(), cfg.seed, cfg.noise_ut,
             InterruptScope::interrupted() ? " (interrupted)" : "");
  print_common_summary(s, cfg.max_chi2_dof);
  if (s.multi_tracker() != nullptr) {
    for (int i = 0; i < cfg.magnets; ++i) {
      const auto iu = static_cast<std::size_t>(i);
      const double n = static_cast<double>(c.magnet_error_count[iu]), nb = static_cast<double>(c.magnet_bound_count[iu]);
      const double e = n > 0 ? std::sqrt(c.magnet_squared_error_sum_mm2[iu] / n) : nan;
      const double b = nb > 0 ? std::sqrt(c.magnet_squared_bound_sum_mm2[iu] / nb) : nan;
      fmt::print(stderr, "  magnet {}  {} frames matched to the truth: RMS error {:.4f} mm; RMS joint Cramer-Rao bound "
                 "{:.4f} mm (ratio {:.2f})\n",
                 i + 1, c.magnet_error_count[iu], e, b, e / b);
    }
  } else {
    fmt::print(stderr, "  position  RMS error {:.4f} mm vs the simulator's truth; mean Cramer-Rao bound {:.4f} mm "
               "(ratio {:.2f})\n",
               rms, crb, rms / crb);
    if (c.filtered_error_count > 0)
      fmt::print(stderr, "  filtered  RMS error {:.4f} mm of the {} filter's estimate on the same frames\n",
                 std::sqrt(c.filtered_squared_error_sum_mm2 / static_cast<double>(c.filtered_error_count)),
                 to_string(s.tracker()->options().motion.model));
  }
  print_timing(s, wall_s);
  fmt::print(stderr, "  temp      {}\n", s.temperature().message());
}

void print_source_summary(const TrackConfig& cfg, const Session& s, double wall_s) {
  const Source& src = s.source();
  fmt::print(stderr, "magtrack-cli {} {}: {} frames, array '{}' ({} sensors, {}), calibration: {}{}\n",
             cfg.serve_after_end ? "view" : "track", src.spec,
             s.counters().frames, printable(s.array().name), s.array().size(), s.array_origin(), s.calibration_origin(),
             InterruptScope::interrupted() ? " (interrupted)" : "");
  if (src.recording != nullptr)
    fmt::print(stderr, "  source    recording of '{}' via {}; {}\n",
               src.recording->device_id.empty() ? std::string("unknown device") : printable(src.recording->device_id),
               src.recording->transport.empty() ? std::string("?") : printable(src.recording->transport),
               src.reader->stats().describe());
  else
    fmt::print(stderr, "  source    {}: {} bytes\n", src.transport->description(), src.transport->counters().bytes_read);
  if (const TransportCounters tc = src.transport->counters(); tc.waits_capped > 0)
    fmt::print(stderr, "  pacing    the recorded time jumped ahead {} times: waited {} ms each, skipped {:.3g} s\n",
               tc.waits_capped, ReplayOptions{}.max_wait.count(), tc.skipped_s);
  if (cfg.busy_poll)
    fmt::print(stderr, "  reading   busy poll: {} reads brought bytes, {} found none\n", s.counters().reads,
               s.counters().empty_reads);
  print_common_summary(s, cfg.max_chi2_dof);
  SilenceWarner::print_summary(s);
  print_timing(s, wall_s);
  const std::string readings = s.temperature_readings();
  fmt::print(stderr, "  temp      {}{}\n", s.temperature().message(), readings.empty() ? std::string() : "; " + readings);
}

}  // namespace

InterruptScope::InterruptScope(Session* session) {
  g_interrupted = 0;
  g_session.store(session);
  previous_ = std::signal(SIGINT, on_sigint);
  // A service manager's stop (SIGTERM) ends the run as Ctrl-C does: the summary is printed, the
  // output closed and the device released, instead of the process dying mid-row.
  previous_term_ = std::signal(SIGTERM, on_sigint);
}
InterruptScope::~InterruptScope() {
  std::signal(SIGTERM, previous_term_);
  std::signal(SIGINT, previous_);
  g_session.store(nullptr);
}
bool InterruptScope::interrupted() noexcept { return g_interrupted != 0; }

std::unique_ptr<Session> open_session(const SessionOptions& options) {
  try {
    return std::make_unique<Session>(options);
  } catch (const Error& e) {
    if (e.kind() == ErrorKind::kUnavailable) throw RuntimeFailure(e.what());
    throw UsageError(e.what());
  }
}

int run_track(const TrackConfig& cfg) {
  check_config(cfg);
  if (cfg.rows) check_output(cfg.output, cfg.force, {cfg.source}, {cfg.array_file, cfg.calibration_file});
  const std::unique_ptr<Session> session = open_session(session_options(cfg));
  Session& s = *session;
  // The motion filter runs with one magnet only (check_config refuses --filter/--smooth with several).
  const MotionFilterOptions* motion = s.tracker() != nullptr ? &s.tracker()->options().motion : nullptr;
  const int motion_lag = motion == nullptr || motion->model == MotionModel::kNone ? -1 : motion->smoother_lag;
  std::optional<OutputFile> output;
  std::optional<PoseRowWriter> rows;
  if (cfg.rows) {
    output.emplace(cfg.output, cfg.force);
    rows.emplace(output->get(), cfg.format, cfg.no_timing, cfg.truth, cfg.magnets, motion_lag);
  }
  std::optional<LiveService> live_view;
  if (!cfg.serve.empty()) live_view.emplace(cfg, s, motion_lag >= 0);
  bool recalibrate = s.temperature().recalibrate();
  if (recalibrate && !cfg.quiet) fmt::print(stderr, "magtrack-cli: warning: {}\n", s.temperature().message());
  if (s.nominal_calibration() && !cfg.quiet)
    fmt::print(stderr, "magtrack-cli: warning: no calibration for {}; using a {}\n", s.source().spec, s.calibration_origin());
  if (!s.calibration_warning().empty() && !cfg.quiet)
    fmt::print(stderr, "magtrack-cli: warning: {}\n", s.calibration_warning());
  // A file source shows how much of it is read (a progress line) in place of the live line.
  const auto source_size = static_cast<double>(file_source_bytes(cfg, s));
  const bool to_terminal = output && output->is_stdout() && isatty(STDOUT_FILENO) != 0;
  ProgressLine progress(source_size > 0.0 && (cfg.progress == ProgressMode::kOn ||
                                              (!to_terminal && progress_wanted(cfg.progress, cfg.quiet))),
                        "track", ProgressLine::Unit::kBytes);
  LiveLine live(!progress.shown() && live_view_wanted(cfg.quiet, output && output->is_stdout()));
  SilenceWarner silence(s.source().spec, cfg.timeout_ms, cfg.quiet, &live);
  silence.set_progress_line(&progress);  // a file on a slow mount can fall silent too
  s.set_silence_observer(&silence);

  // Rows go out after every read when someone may be waiting for them (a device, a paced replay or
  // simulation, a pipe on stdin); a file, also one redirected to stdin, is read and written in blocks.
  const bool flush_each_read =
      s.source().live || cfg.realtime || (s.source().spec == "-" && !stdin_is_regular_file());
  InterruptScope interrupt(&s);
  const auto wall_start = std::chrono::steady_clock::now();
  s.run([&](const SessionFrame& f) {
    if (rows) {
      rows->write(f);
      if (flush_each_read && f.end_of_burst) rows->flush();
    }
    if (live_view) live_view->publish(f, s);
    if (f.recalibrate != recalibrate) {
      recalibrate = f.recalibrate;
      if (recalibrate && !cfg.quiet) {
        live.clear();
        progress.clear();
        fmt::print(stderr, "magtrack-cli: warning: {}\n", s.temperature().message());
      }
    }
    if (progress.tick()) progress.update(static_cast<double>(source_bytes_read(s)), source_size);
    if (live.due()) {
      const DecoderCounters& c = s.decoder_counters();
      if (f.poses != nullptr)
        live.show(s.counters().frames, *f.poses, f.fit_us, c.frames_rejected() + c.frames_missing,
                  recalibrate ? "RECALIBRATE" : nullptr);
      else
        live.show(s.counters().frames, *f.pose, f.fit_us, c.frames_rejected() + c.frames_missing,
                  recalibrate ? "RECALIBRATE" : nullptr);
    }
  });
  live.clear();
  progress.set_final(static_cast<double>(source_bytes_read(s)), source_size);
  progress.finish();
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
  if (rows) {
    rows->finish(s.tracker() != nullptr ? &s.tracker()->motion_filter() : nullptr);
    rows->flush();
    output->finish();
  }
  if (live_view) {
    live_view->source_ended();
    if (cfg.serve_after_end && !InterruptScope::interrupted()) {
      fmt::print(stderr, "magtrack-cli: the source has ended ({}); still serving its last pose: Ctrl-C to quit\n",
                 s.end() == SessionEnd::kSourceFailed ? s.end_message() : std::string(to_string(s.end())));
      live_view->serve_until_interrupted();
    }
  }

  if (!cfg.quiet) {
    if (cfg.simulate) print_simulated_summary(cfg, s, wall);
    else print_source_summary(cfg, s, wall);
    if (rows && !output->is_stdout()) fmt::print(stderr, "  output    {} rows -> {}\n", rows->rows(), cfg.output);
  }
  if (live_view) live_view->finish(cfg.quiet);
  const std::uint64_t written = rows ? rows->rows() : s.counters().frames;
  if (s.end() == SessionEnd::kSourceFailed)
    throw RuntimeFailure(fmt::format("{}; the {} {} before it were {}", s.end_message(), written,
                                     rows ? "rows" : "poses", rows ? "written" : "served"));
  if (const std::optional<std::string> why = s.no_frames_reason()) throw UsageError(*why);
  return 0;
}

int run_view(TrackConfig cfg) {
  cfg.rows = false;
  cfg.serve_after_end = true;
  return run_track(cfg);
}

SensorArray load_array(const std::string& file) {
  try {
    return load_array_file(file);
  } catch (const Error& e) {
    throw UsageError(e.what());
  }
}

}  // namespace magtrack::cli
