// `track`: a magtrack::Session (the library's bytes -> FrameDecoder -> Calibration -> Tracker path) from
// the simulated array (`--simulate`) or a source (a recording, a raw byte file, stdin or a device), its
// poses written as rows, a live line and a summary on stderr. `demo` is `track --simulate` with fixed
// settings.
#pragma once

#include <cstdint>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>

#include "magtrack/error.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/session.hpp"
#include "output.hpp"
#include "progress_line.hpp"

namespace magtrack::cli {

// Bad input found after parsing (e.g. an invalid array file): exit code 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};
// The run could not be done (e.g. output not writable): exit code 1.
class RuntimeFailure : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct TrackConfig {
  bool simulate = false;
  std::string source;             // without --simulate: rec:FILE, file:FILE, -, a path or a device spec
  std::string scene = "circle";   // circle | static | zsweep | rotating | two-magnets | three-magnets
  int magnets = 1;                // magnets to track (1: today's columns; N > 1: m<i>_ columns)
  std::uint64_t frames = 1000;    // simulate: frames to make (0: until interrupted); source: at most this
                                  // many rows (0: all)
  double rate_hz = defaults::kFrameRateHz;  // simulate: the frame rate; source: see source_rate_hz
  double source_rate_hz = 0.0;    // source: the device's frame rate: time_s = seq / rate (0: host time)
  std::uint64_t seed = 1;
  double noise_ut = defaults::kNoiseSigma * 1e6;  // per axis, uT
  std::string array_file;         // empty: the recording's, else the paper 3+5 array
  std::string calibration_file;   // source: --calibration FILE
  std::size_t sensors = 0;        // source: K of the frames (0: the array's)
  OutputFormat format = OutputFormat::kCsv;
  std::string output = "-";       // "-": stdout
  bool force = false;             // replace an existing output file
  double timeout_ms = 2000.0;     // live source: warn after this long without a byte
  double silence_timeout_s = 0.0; // live source: end the run (exit 1) after this long without a byte (0: never)
  bool quiet = false;
  // A file source read unpaced: bytes read of its size on stderr (a terminal, or --progress).
  ProgressMode progress = ProgressMode::kAuto;
  bool no_timing = false;
  bool truth = false;
  bool realtime = false;          // simulate: pace at rate_hz; rec: by the recorded times; file: at --rate
  double speed = 1.0;             // rec: with realtime
  double corrupt = 0.0;           // probability per frame of one flipped bit on the wire
  double max_chi2_dof = 10.0;     // 0: the Tracker's chi-square test
  double noise_model_ut = 0.0;    // source: the fit's noise sigma per axis, uT (0: 0.15 uT + quantisation)
  bool busy_poll = false;         // source: spin on non-blocking reads (lowest latency; burns a core)
  // The board's temperature, degC (NaN: unknown). Checked against the calibration's (the "recalibrate"
  // alert). Simulated: the array runs at this temperature (its sensor errors drift) while its calibration
  // stays the one taken at the reference temperature.
  double temperature_c = std::numeric_limits<double>::quiet_NaN();
  // A live device: its temperature is asked before the stream starts and every this many seconds while
  // it runs (0: only before), unless --temperature gives it (magtrack::Session).
  double temperature_interval_s = 10.0;
  // The live view (tools/live): serve the poses over HTTP at [HOST:]PORT (empty: no server).
  std::string serve;
  std::size_t max_clients = 8;    // event streams at once
  bool rows = true;               // write pose rows (`view` writes none)
  bool serve_after_end = false;   // `view`: keep serving the last pose after the source ends, until Ctrl-C
  // The fit's magnet model (parse_magnet_model: dipole, sphere, cylinder:D_mm,H_mm); simulate: also the
  // simulated magnet's, unless sim_magnet gives another.
  std::string magnet = "dipole";
  std::string sim_magnet;
  std::string filter = "none";  // motion filter: none, cv, ca
  int smooth_lag = 0;           // fixed-lag smoother, frames (0: off; on: the filter defaults to cv)
};

// The array of --array FILE (the paper's 3 + 5 array when empty); a bad file is a UsageError that says
// where the format is described.
SensorArray load_array(const std::string& file);

// Runs the pipeline; returns the exit code. Throws UsageError / RuntimeFailure.
int run_track(const TrackConfig& config);
// `view`: run_track without rows, serving the live view until Ctrl-C.
int run_view(TrackConfig config);

// The in-process simulation a command's --scene, --seed, --noise-uT, --rate, --corrupt and --frames
// describe (TrackConfig, RecordConfig).
template <class Config>
SimulationOptions simulation_of(const Config& c) {
  SimulationOptions sim;
  sim.scene = c.scene;
  sim.seed = c.seed;
  sim.noise_ut = c.noise_ut;
  sim.rate_hz = c.rate_hz;
  sim.corrupt = c.corrupt;
  sim.frames = c.frames;
  return sim;
}

// Opens a session; a library Error becomes a UsageError (bad input) or a RuntimeFailure (unavailable).
std::unique_ptr<Session> open_session(const SessionOptions& options);

// While the object lives, SIGINT (Ctrl-C) and SIGTERM stop `session` (the summary is still printed).
// interrupted() says whether one did.
class InterruptScope {
 public:
  explicit InterruptScope(Session* session);
  ~InterruptScope();
  InterruptScope(const InterruptScope&) = delete;
  InterruptScope& operator=(const InterruptScope&) = delete;
  static bool interrupted() noexcept;

 private:
  void (*previous_)(int) = nullptr;
  void (*previous_term_)(int) = nullptr;
};

}  // namespace magtrack::cli
