// Session: the one path from bytes to poses. Opens a source (source.hpp: a recording, a raw byte file,
// stdin, a device, or the in-process simulated array), asks a live device what it is and checks its
// sensor map against the array and the calibration, then reads, decodes (FrameDecoder), calibrates
// (Calibration::apply) and tracks (Tracker) every frame, and hands out one SessionFrame per frame.
//
//   magtrack::SessionOptions options;
//   options.source = "rec:run.mtrec";               // or a device: "usb", "tcp:127.0.0.1:7700", "sim:..."
//   magtrack::Session session(options);             // throws magtrack::Error (source, array, calibration)
//   while (const magtrack::SessionFrame* f = session.next()) use(f->pose->fit.dipoles[0].position);
//   if (session.end() == magtrack::SessionEnd::kSourceFailed) report(session.end_message());
//
// Two ways to take the frames, the same frames either way: pull (next(), nullptr at the end) or a
// callback (run(fn), which calls next() until the end). After the end, end() says why: the stream ended
// (a file, a recording, a finished simulation), the frame or time limit was reached, stop() was called,
// or the source failed (a live device never ends its stream by itself: end of file, a child process
// exiting or a peer closing before the run's own end are failures, as is an I/O error).
//
// Per frame there is no allocation, no lock and no exception: the read buffer, the decoded-frame queue,
// the field frame and the fit's workspace are allocated when the session opens. (The in-process
// simulator allocates while it synthesises frames; that is the simulator, not the pipeline.)
//
// Threads: one thread calls next()/run(); stop() may be called from any thread (or a signal handler:
// it only stores an atomic flag). A blocking read waits at most `read_wait`, so stop takes effect within
// that time.
//
// Reading: blocking by default (the read sleeps in the kernel until bytes arrive); busy_poll spins on
// zero-timeout reads instead (one non-blocking system call per attempt, none for USB): no wake-up
// latency, the caches stay warm, but it burns a core (docs/cli.md, Speed).
#pragma once

#include "magtrack/defaults.hpp"
#include "magtrack/export.hpp"

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "magtrack/calibration.hpp"
#include "magtrack/field_frame.hpp"
#include "magtrack/frame_decoder.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/raw_frame.hpp"
#include "magtrack/multi_tracker.hpp"
#include "magtrack/recording.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/source.hpp"
#include "magtrack/tracker.hpp"

namespace magtrack {

// The in-process simulated array (sim_device.hpp): the synthetic sensor model samples a scene, its
// frames go through the wire codec and reach the decoder in USB-packet-sized chunks.
struct MAGTRACK_EXPORT SimulationOptions {
  std::string scene = "circle";     // sim::scene_names(): circle, static, zsweep, rotating, fast-circle, two-magnets, three-magnets
  std::uint64_t seed = 1;           // sensor errors, noise and chunking
  double noise_ut = defaults::kNoiseSigma * 1e6;  // white noise per axis, uT
  double rate_hz = defaults::kFrameRateHz;        // frame rate
  double corrupt = 0.0;             // probability per frame of one flipped bit on the wire
  // The board's temperature, degC (NaN: the simulator's reference temperature). The array runs at it
  // (its sensor errors drift) while its calibration stays the one taken at the reference temperature
  // (the simulator's exact one), or the one given (a temperature-compensated file follows the drift).
  double temperature_c = std::numeric_limits<double>::quiet_NaN();
  std::uint64_t frames = 1000;      // frames to make (0: until stopped)
  // The simulated magnet's field model (every magnet of the scene): the point dipole, or a finite shape.
  MagnetModel magnet;
  bool IsValid(std::string* error = nullptr) const;
};

struct MAGTRACK_EXPORT SessionOptions {
  // The source: a spec (source.hpp), or `simulation` (then `source` stays empty).
  std::string source;
  std::optional<SimulationOptions> simulation;

  // The array: `array` when set, else `array_file`, else the recording's, else a simulated scene's
  // (sim::scene_array), else the paper's 3 + 5 array.
  std::optional<SensorArray> array;
  std::string array_file;
  // The calibration: `calibration` when set, else `calibration_file` (a file, or sim:SEED), else the
  // recording's, else a simulated source's exact one, else the nominal one (Session::nominal_calibration()).
  std::optional<Calibration> calibration;
  std::string calibration_file;
  std::size_t num_sensors = 0;      // K of the frames (0: the array's; a device: must be its K)
  bool sensors_from_stream = false; // decode only (calibrate off), num_sensors 0: K is the stream's

  // Pacing and time.
  bool realtime = false;            // simulation: at rate_hz; rec: by the recorded times; file: / -: at frame_rate_hz
  double speed = 1.0;               // rec: with realtime
  double frame_rate_hz = 0.0;       // > 0: a frame's time is sequence / rate; else the receive time since the first
                                    // frame (simulation: its rate)
  TransportOptions transport;       // device settings (sim: program, USB, tty, TCP)

  // Stages: tracking needs the calibration; without either, frames are decoded only.
  bool calibrate = true;
  bool track = true;
  // The tracker: `tracker` when set; else the defaults with noise_sigma from noise_model_ut (0: 0.15 uT,
  // the simulation's noise) plus the quantisation step, and max_chi2_per_dof = max_chi2_dof.
  std::optional<TrackerOptions> tracker;
  double noise_model_ut = 0.0;
  double max_chi2_dof = 10.0;       // 0: the Tracker's chi-square test
  // Magnets to track: 1 (the Tracker, SessionFrame::pose) or up to kMaxDipoles (the MultiTracker, with
  // the same tracker options: SessionFrame::poses).
  int magnets = 1;
  // With the default tracker (one magnet): its fit's magnet model (empty: the point dipole) and motion
  // filter.
  std::vector<MagnetModel> magnet_models;
  MotionFilterOptions motion;
  bool fit_timing = true;           // time every fit (SessionFrame::fit_us, SessionCounters::fit_us)

  // Limits: the session ends (kFrameLimit, kTimeLimit) when one is reached; 0: none.
  std::uint64_t max_frames = 0;
  double max_duration_s = 0.0;

  // Temperature: the board's, degC; NaN: a live device is asked before the stream starts and every
  // temperature_interval_s while it runs (0: only before). Checked against the calibration's range
  // (check_temperature: the "recalibrate" alert), and passed to Calibration::apply, so a
  // temperature-compensated calibration corrects every frame for the drift.
  double temperature_c = std::numeric_limits<double>::quiet_NaN();
  double temperature_interval_s = 10.0;

  // Reading.
  bool busy_poll = false;
  std::size_t read_bytes = 0;       // bytes asked per read; 0: 4 KiB for live and paced sources, 256 KiB else
  std::chrono::microseconds read_wait{std::chrono::milliseconds(100)};  // longest blocking read

  // Silence of a live source (no byte for this long; a device streams continuously): a warning at
  // silence_warning_s (counted; a SilenceObserver hears it), the end (kSourceFailed) at
  // silence_timeout_s. 0: never.
  double silence_warning_s = 2.0;
  double silence_timeout_s = 0.0;

  bool IsValid(std::string* error = nullptr) const;
};

enum class SessionEnd : std::uint8_t {
  kRunning,       // not ended yet
  kEndOfStream,   // a file, stdin, a recording or the simulation ended
  kFrameLimit,    // max_frames frames handed out
  kTimeLimit,     // max_duration_s passed
  kStopped,       // stop() was called
  kSourceFailed,  // the source failed or a live device's stream ended (end_message() says which)
};
MAGTRACK_EXPORT const char* to_string(SessionEnd end) noexcept;

// Nearest-rank quantiles of fit times from a fixed histogram (0.1 us bins up to 10 ms, then overflow).
class MAGTRACK_EXPORT TimeHistogram {
 public:
  TimeHistogram() : bins_(kBins + 1, 0) {}
  void add(double us) noexcept {
    const double b = us * 10.0;
    const std::size_t i = b < 0.0 ? 0 : (b >= static_cast<double>(kBins) ? kBins : static_cast<std::size_t>(b));
    ++bins_[i];
    ++count_;
    sum_ += us;
  }
  std::uint64_t count() const noexcept { return count_; }
  double sum() const noexcept { return sum_; }
  // Upper edge of the bin holding the q-quantile, us (NaN when empty; 10000 for the overflow bin).
  double quantile(double q) const noexcept;

 private:
  static constexpr std::size_t kBins = 100'000;
  std::vector<std::uint64_t> bins_;
  std::uint64_t count_ = 0;
  double sum_ = 0.0;
};

// One frame as the session hands it out. Valid until the next call of next().
struct MAGTRACK_EXPORT SessionFrame {
  const RawFrame* raw = nullptr;
  const FieldFrame* field = nullptr;  // calibrated field (nullptr when calibrate is off)
  const Pose* pose = nullptr;         // the tracker's pose (nullptr when track is off)
  double time_s = 0.0;                // see SessionOptions::frame_rate_hz
  double fit_us = 0.0;                // time of Tracker::update (0 when not timed)
  std::uint64_t missing_before = 0;   // frames lost in sequence gaps just before this one
  std::uint64_t rejected_before = 0;  // corrupted runs the decoder rejected just before this one
  std::size_t excluded_readings = 0;  // sensors of this frame the calibration marked invalid
  // The simulation's truth for this frame (nullptr for other sources), the position error of a converged
  // pose against it and the Cramer-Rao bound of the position there (norm of the sigmas), mm.
  const sim::SceneState* truth = nullptr;
  double error_mm = std::numeric_limits<double>::quiet_NaN();
  double crb_mm = std::numeric_limits<double>::quiet_NaN();
  // Several magnets (SessionOptions::magnets > 1): the MultiTracker's pose (pose is then nullptr), and
  // per identity i the truth magnet it is matched to (index into truth->dipoles by the least total
  // position error, -1 when not matched), its position error and its joint-fit Cramer-Rao bound, mm.
  const MultiPose* poses = nullptr;
  std::array<int, kMaxDipoles> magnet_truth{-1, -1, -1, -1};
  std::array<double, kMaxDipoles> magnet_error_mm{};
  std::array<double, kMaxDipoles> magnet_crb_mm{};
  bool recalibrate = false;           // the temperature alert is on (check_temperature)
  // No more decoded data is in hand after this frame: the next one needs another read. A consumer that
  // forwards frames as they come (a live display, a pipe) flushes its output here.
  bool end_of_burst = false;
};

struct MAGTRACK_EXPORT SessionCounters {
  std::uint64_t frames = 0;             // frames handed out
  std::uint64_t excluded_readings = 0;  // sensor readings the calibration marked invalid
  std::uint64_t reads = 0;              // reads that brought bytes
  std::uint64_t empty_reads = 0;        // reads that brought nothing (timeouts; busy poll: the spins)
  // Time inside the reads of a source that sets the pace (a live device, stdin, realtime): waiting for
  // its bytes, not work of the session (0 for files and the unpaced simulation, whose reads are work).
  std::uint64_t wait_ns = 0;
  TimeHistogram fit_us;                 // fits of valid frames
  // Simulation: converged frames with truth, their squared position errors (mm^2) and bounds (mm).
  std::uint64_t error_count = 0, bound_count = 0;
  double squared_error_sum_mm2 = 0.0, bound_sum_mm = 0.0;
  // The same per identity (several magnets), with the bound as a sum of squares (its RMS is comparable
  // with the RMS error).
  std::array<std::uint64_t, kMaxDipoles> magnet_error_count{}, magnet_bound_count{};
  std::array<double, kMaxDipoles> magnet_squared_error_sum_mm2{}, magnet_squared_bound_sum_mm2{};
  // With a motion filter: its estimates' position errors on the same frames (mm^2).
  std::uint64_t filtered_error_count = 0;
  double filtered_squared_error_sum_mm2 = 0.0;
  std::uint64_t reject_spacing = 0;     // bytes between the last two rejected runs' starts
  // A live source's silent spells (no byte for silence_warning_s or longer) and the longest silence, s.
  std::uint64_t silences = 0;
  double longest_silence_s = 0.0;
};

// Hears a live source fall silent (no byte for silence_warning_s) and come back. Called from the
// thread that calls next(), at most twice per silent spell (never per frame).
class MAGTRACK_EXPORT SilenceObserver {
 public:
  virtual ~SilenceObserver() = default;
  virtual void on_silence(double silent_s) = 0;  // silent for silence_warning_s now
  virtual void on_resumed(double silent_s) = 0;  // bytes again after silent_s of silence
};

// Receives every read's bytes before they are decoded (a recorder keeps the raw stream).
class MAGTRACK_EXPORT ByteObserver {
 public:
  virtual ~ByteObserver() = default;
  virtual void on_bytes(std::span<const std::uint8_t> bytes, std::uint64_t receive_time_ns) = 0;
  virtual void on_idle() {}  // a read brought nothing
};

class MAGTRACK_EXPORT Session {
 public:
  // Opens the source and prepares every stage. Throws magtrack::Error: kInvalidInput for bad options, a
  // bad spec, array or calibration, a device whose sensors are not the array's; kUnavailable for a device
  // that cannot be opened or does not answer.
  explicit Session(const SessionOptions& options);
  // Tracks a transport the caller opened (an app's own link, a pipe); options.source stays empty.
  // starts_at_frame: the first byte read begins a frame (else the decoder discards up to the first 0xFF).
  Session(std::unique_ptr<Transport> transport, const SessionOptions& options, bool starts_at_frame = false);
  ~Session();
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  // The next frame, or nullptr once the session has ended (then end() says why). Never throws.
  const SessionFrame* next() noexcept;
  // Calls on_frame(const SessionFrame&) for every frame until the end; returns end().
  template <class F>
  SessionEnd run(F&& on_frame) {
    while (const SessionFrame* f = next()) on_frame(*f);
    return end();
  }
  // Ends the session at the next frame or read (from any thread; async-signal-safe).
  void stop() noexcept { stop_requested_.store(true, std::memory_order_relaxed); }

  SessionEnd end() const noexcept { return end_; }
  // Why it ended, for people ("tcp 127.0.0.1:7700: the device's stream ended (a live device never ends
  // by itself)"); empty while running.
  const std::string& end_message() const noexcept { return end_message_; }
  // When no frame at all could be decoded: why, with a hint (frames of another K; an empty file or a
  // recording without data). Nothing when frames were decoded, or when no byte was read before a stop
  // or a limit.
  std::optional<std::string> no_frames_reason() const;

  // What the session opened and chose.
  const Source& source() const noexcept { return source_; }
  const SensorArray& array() const noexcept { return array_; }
  const std::string& array_origin() const noexcept { return array_origin_; }
  const Calibration& calibration() const noexcept { return calibration_; }
  const std::string& calibration_origin() const noexcept { return calibration_origin_; }
  bool nominal_calibration() const noexcept { return nominal_; }
  // Set when the calibration is one its quality gates rejected (only its accepted sensors are used).
  const std::string& calibration_warning() const noexcept { return calibration_warning_; }
  const TrackerOptions& tracker_options() const noexcept { return tracker_options_; }
  const DecoderOptions& decoder_options() const noexcept { return decoder_options_; }
  bool simulated() const noexcept { return simulation_ != nullptr; }

  // Counters.
  const SessionCounters& counters() const noexcept { return counters_; }
  const DecoderCounters& decoder_counters() const noexcept { return decoder_->counters(); }
  const Tracker* tracker() const noexcept { return tracker_.get(); }  // nullptr with several magnets
  Tracker* tracker() noexcept { return tracker_.get(); }
  const MultiTracker* multi_tracker() const noexcept { return multi_.get(); }  // nullptr with one

  // The temperature check against the calibration (updated by each reading of a live device's).
  const TemperatureCheck& temperature() const noexcept { return temperature_; }
  // A live device's readings: "device 25.0 C at start; read 12 times while streaming, last 26.1 C".
  // Empty for other sources or when the temperature was given.
  std::string temperature_readings() const;

  // The recorder's hook (nullptr: none); call before the first next().
  void set_byte_observer(ByteObserver* observer) noexcept { observer_ = observer; }
  void set_silence_observer(SilenceObserver* observer) noexcept { silence_observer_ = observer; }

 private:
  class SimulatedSource;
  class TemperatureWatch;
  struct Queued;
  class QueueSink;

  void open(const SessionOptions& options, std::unique_ptr<Transport> transport, bool starts_at_frame);
  void open_source(const SessionOptions& options);
  void use_given_array(const SessionOptions& options);
  void choose_array_and_calibration(const SessionOptions& options);
  void check_rejected_calibration();
  void make_stages(const SessionOptions& options);
  bool fill() noexcept;
  bool read_once() noexcept;
  void finish(SessionEnd why, std::string message = {}) noexcept;
  void end_of_source() noexcept;
  void process(const Queued& q) noexcept;
  void process_multi() noexcept;
  void poll_temperature() noexcept;
  void watch_silence(bool got_bytes) noexcept;
  void notify_silence(bool silent, double silent_s) noexcept;
  static void spin_pause() noexcept;

  SessionOptions options_;
  Source source_;
  SimulatedSource* simulation_ = nullptr;  // owned by source_.transport
  SensorArray array_;
  std::string array_origin_;
  Calibration calibration_;
  std::string calibration_origin_;
  std::string calibration_warning_;
  bool nominal_ = false;
  TrackerOptions tracker_options_;
  DecoderOptions decoder_options_;
  std::unique_ptr<FrameDecoder> decoder_;
  std::unique_ptr<Tracker> tracker_;
  std::unique_ptr<MultiTracker> multi_;
  std::unique_ptr<QueueSink> queue_;
  std::unique_ptr<TemperatureWatch> watch_;
  TemperatureCheck temperature_;
  FieldFrame field_;
  DipoleFitResult bound_;
  SessionFrame frame_;
  SessionCounters counters_;
  ByteObserver* observer_ = nullptr;
  SilenceObserver* silence_observer_ = nullptr;
  std::chrono::steady_clock::time_point last_bytes_;
  bool silent_ = false;

  std::vector<std::uint8_t> buffer_;
  std::size_t read_len_ = 0, feed_pos_ = 0;
  std::uint64_t read_time_ns_ = 0;
  bool source_done_ = false;
  bool paced_ = false;  // the source sets the pace: time in its reads is waiting (counters_.wait_ns)
  ReadStatus source_status_ = ReadStatus::kData;
  bool have_first_time_ = false;
  std::uint64_t first_time_ns_ = 0;
  std::chrono::steady_clock::time_point start_;
  std::chrono::microseconds timeout_{0};

  std::atomic<bool> stop_requested_{false};
  SessionEnd end_ = SessionEnd::kRunning;
  std::string end_message_;
};

}  // namespace magtrack
