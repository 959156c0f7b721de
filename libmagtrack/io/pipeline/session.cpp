#include "magtrack/session.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <deque>
#include <thread>
#include <utility>

#include "magtrack/error.hpp"
#include "magtrack/sim_device.hpp"
#include "magtrack/wire.hpp"
#include "transport/pacing.hpp"

namespace magtrack {
namespace {

// Bytes handed to the decoder at a time: bounds the frames queued from one read (the queue is sized for
// it), whatever the read size.
constexpr std::size_t kFeedBytes = 2048;
constexpr std::size_t kQueueCapacity = kFeedBytes / wire::frame_size(1) + 2;

bool bad(std::string* why, std::string text) {
  if (why != nullptr) *why = std::move(text);
  return false;
}

bool finite_at_least(double x, double lo) { return std::isfinite(x) && x >= lo; }

}  // namespace

const char* to_string(SessionEnd end) noexcept {
  switch (end) {
    case SessionEnd::kRunning: return "running";
    case SessionEnd::kEndOfStream: return "end of stream";
    case SessionEnd::kFrameLimit: return "frame limit";
    case SessionEnd::kTimeLimit: return "time limit";
    case SessionEnd::kStopped: return "stopped";
    case SessionEnd::kSourceFailed: return "source failed";
  }
  return "unknown";
}

double TimeHistogram::quantile(double q) const noexcept {
  if (count_ == 0) return std::nan("");
  const auto rank = static_cast<std::uint64_t>(std::ceil(q * static_cast<double>(count_)));
  std::uint64_t seen = 0;
  for (std::size_t i = 0; i < bins_.size(); ++i) {
    seen += bins_[i];
    if (seen >= std::max<std::uint64_t>(rank, 1)) return static_cast<double>(i + 1) / 10.0;
  }
  return static_cast<double>(kBins) / 10.0;
}

bool SimulationOptions::IsValid(std::string* why) const {
  if (!(rate_hz > 0.0) || !std::isfinite(rate_hz))
    return bad(why, fmt::format("SimulationOptions::rate_hz {}: must be a positive number of frames per second", rate_hz));
  if (!finite_at_least(noise_ut, 0.0)) return bad(why, fmt::format("SimulationOptions::noise_ut {}: must be zero or a positive number", noise_ut));
  if (!(corrupt >= 0.0 && corrupt <= 1.0)) return bad(why, fmt::format("SimulationOptions::corrupt {}: must be a probability in [0, 1]", corrupt));
  if (std::isinf(temperature_c)) return bad(why, "SimulationOptions::temperature_c: must be a finite number of degC");
  if (std::string m; !magnet.IsValid(&m)) return bad(why, "SimulationOptions::magnet: " + m);
  const auto names = sim::scene_names();
  if (std::find(names.begin(), names.end(), scene) == names.end())
    return bad(why, fmt::format("SimulationOptions::scene {}: unknown scene; use circle, static, zsweep, rotating, fast-circle, two-magnets or three-magnets", scene));
  return true;
}

bool SessionOptions::IsValid(std::string* why) const {
  if (simulation.has_value() == !source.empty())
    return bad(why, source.empty() ? "give a source (rec:FILE, file:FILE, - for stdin, a device) or a simulation"
                                   : fmt::format("a simulation and a source ('{}') exclude each other; give one", source));
  if (simulation && !simulation->IsValid(why)) return false;
  if (track && !calibrate) return bad(why, "SessionOptions::track needs SessionOptions::calibrate (tracking needs the calibration stage)");
  if (magnets < 1 || magnets > kMaxDipoles) return bad(why, fmt::format("SessionOptions::magnets {}: must be 1..{}", magnets, kMaxDipoles));
  if (magnets > 1 && (motion.model != MotionModel::kNone || motion.smoother_lag > 0))
    return bad(why, fmt::format("SessionOptions::motion: the motion filter follows one magnet; not with SessionOptions::magnets {}", magnets));
  if (num_sensors > wire::kMaxSensors)
    return bad(why, fmt::format("SessionOptions::num_sensors {}: the wire format carries 1..{} sensors", num_sensors, wire::kMaxSensors));
  if (!(speed > 0.0) || !std::isfinite(speed)) return bad(why, "SessionOptions::speed: must be a positive number (1: as recorded)");
  if (!finite_at_least(frame_rate_hz, 0.0)) return bad(why, "SessionOptions::frame_rate_hz: must be zero or a positive number of frames per second");
  if (!finite_at_least(noise_model_ut, 0.0)) return bad(why, "SessionOptions::noise_model_ut: must be zero or a positive number");
  if (!finite_at_least(max_chi2_dof, 0.0)) return bad(why, "SessionOptions::max_chi2_dof: must be zero or a positive number");
  if (!finite_at_least(max_duration_s, 0.0)) return bad(why, "SessionOptions::max_duration_s: must be zero or a positive number of seconds");
  if (!finite_at_least(temperature_interval_s, 0.0))
    return bad(why, "SessionOptions::temperature_interval_s: must be zero or a positive number of seconds");
  if (std::isinf(temperature_c)) return bad(why, "SessionOptions::temperature_c: must be a finite number of degC");
  if (!finite_at_least(silence_warning_s, 0.0) || !finite_at_least(silence_timeout_s, 0.0))
    return bad(why, "SessionOptions::silence_warning_s and SessionOptions::silence_timeout_s: must be zero or a positive time");
  if (read_bytes != 0 && (read_bytes < 64 || read_bytes > (std::size_t{64} << 20)))
    return bad(why, "SessionOptions::read_bytes must be 64 B .. 64 MiB (0: chosen by the source)");
  if (!busy_poll && read_wait.count() <= 0) return bad(why, "SessionOptions::read_wait: a blocking read (busy_poll false) needs a positive wait");
  return true;
}

// The in-process simulated array as a Transport: each read hands out one chunk of the simulated wire
// (1..128 bytes, like a USB packet), synthesising frames as needed, paced at the frame rate with
// `realtime`. The chunks carry the device clock as their time (start + i / rate), or the real time
// when paced. The truth of every frame is kept until the session has used it.
class Session::SimulatedSource final : public Transport {
 public:
  SimulatedSource(const SensorArray& geometry, const SimulationOptions& o, bool realtime)
      : wire_(geometry, o.scene, o.seed, o.noise_ut, o.rate_hz, o.corrupt, o.temperature_c, sim::MagnetShape::from(o.magnet)),
        options_(o),
        realtime_(realtime),
        start_ns_(steady_now_ns()) {}

  ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept override {
    try {
      while (chunks_.empty()) {
        if (options_.frames != 0 && made_ >= options_.frames) {
          if (flushed_) return {0, ReadStatus::kEnd, time_ns_};
          flushed_ = true;
          wire_.take_chunks([&](std::span<const std::uint8_t> c) { keep(c); }, /*all=*/true);
          continue;
        }
        if (realtime_ && !due(timeout)) return {0, ReadStatus::kTimeout, steady_now_ns()};
        make_frame();
      }
    } catch (const std::exception& e) {
      failure_ = e.what();
      return {0, ReadStatus::kDisconnected, steady_now_ns()};
    }
    auto& [bytes, time] = chunks_.front();
    const std::size_t n = std::min(out.size(), bytes.size() - taken_);
    std::copy_n(bytes.begin() + static_cast<std::ptrdiff_t>(taken_), n, out.begin());
    taken_ += n;
    const ReadResult r{n, ReadStatus::kData, time};
    if (taken_ == bytes.size()) {
      chunks_.pop_front();
      taken_ = 0;
    }
    bytes_read_ += n;
    return r;
  }
  void write(std::span<const std::uint8_t>) override { throw Error("the simulated array takes no commands"); }
  std::string description() const override {
    return fmt::format("simulated array (scene {}, {} Hz)", options_.scene, options_.rate_hz);
  }
  TransportCounters counters() const override { return {bytes_read_, 0, 0, 0}; }
  bool writable() const override { return false; }

  // The scene at that sequence number (older truths are dropped), or nullptr.
  const sim::SceneState* truth(std::uint64_t sequence) {
    while (!truths_.empty() && truths_.front().first < sequence) truths_.pop_front();
    return (!truths_.empty() && truths_.front().first == sequence) ? &truths_.front().second : nullptr;
  }
  const sim::SimulatedWire& wire() const { return wire_; }
  const std::string& failure() const { return failure_; }

 private:
  // True when the next frame is due; else sleeps towards it for at most `timeout`.
  bool due(std::chrono::microseconds timeout) {
    return io_detail::sleep_until_due(steady_now_ns(), io_detail::frame_due_ns(start_ns_, made_, options_.rate_hz), timeout);
  }
  void make_frame() {
    sim::SyntheticFrame f = wire_.next_frame();
    truths_.emplace_back(f.sequence, std::move(f.state));
    time_ns_ = realtime_ ? steady_now_ns()
                         : start_ns_ + static_cast<std::uint64_t>(std::llround(static_cast<double>(made_) * 1e9 / options_.rate_hz));
    ++made_;
    wire_.take_chunks([&](std::span<const std::uint8_t> c) { keep(c); });
  }
  void keep(std::span<const std::uint8_t> c) { chunks_.emplace_back(std::vector<std::uint8_t>(c.begin(), c.end()), time_ns_); }

  sim::SimulatedWire wire_;
  SimulationOptions options_;
  bool realtime_;
  std::uint64_t start_ns_;
  std::uint64_t made_ = 0;
  std::uint64_t time_ns_ = 0;
  bool flushed_ = false;
  std::deque<std::pair<std::vector<std::uint8_t>, std::uint64_t>> chunks_;
  std::size_t taken_ = 0;
  std::deque<std::pair<std::uint64_t, sim::SceneState>> truths_;
  std::uint64_t bytes_read_ = 0;
  std::string failure_;
};

// Asks a live device's temperature every `interval` while frames stream (a `temp` command; DeviceStream
// takes the reply out of the stream, no frame is lost). poll() runs once per read: it compares the time
// and, rarely, writes one command line.
class Session::TemperatureWatch {
 public:
  TemperatureWatch(DeviceStream& device, std::chrono::milliseconds interval)
      : device_(device), interval_(interval), next_(std::chrono::steady_clock::now() + interval) {}

  // The latest reading when one arrived since the last call.
  std::optional<double> poll(std::chrono::steady_clock::time_point now) noexcept {
    if (interval_.count() <= 0) return std::nullopt;
    if (now >= next_ && !write_failed_) {
      next_ = now + interval_;
      try {
        device_.request_temperature();
      } catch (const std::exception&) {
        write_failed_ = true;  // the device went away: the read sees the stream end
      }
    }
    const DeviceStream::Readings& r = device_.readings();
    if (r.answered == seen_answers_) return std::nullopt;
    seen_answers_ = r.answered;
    return r.last_c;
  }

  std::string describe() const {
    const DeviceStream::Readings& r = device_.readings();
    const auto& start = device_.start_temperature_c();
    std::string s = start ? fmt::format("device {:.1f} C at start", *start) : std::string("the device has no thermometer");
    if (interval_.count() <= 0) return s + "; not read while streaming (--temperature-interval 0)";
    if (r.answered > 0) s += fmt::format("; read {} times while streaming, last {:.1f} C", r.answered, r.last_c);
    if (r.unavailable > 0) s += fmt::format("; {} requests refused", r.unavailable);
    if (r.unanswered > 0) s += fmt::format("; {} unanswered", r.unanswered);
    return s;
  }

 private:
  DeviceStream& device_;
  std::chrono::milliseconds interval_;
  std::chrono::steady_clock::time_point next_;
  std::uint64_t seen_answers_ = 0;
  bool write_failed_ = false;
};

struct Session::Queued {
  RawFrame raw;
  std::uint64_t missing = 0, rejected = 0;
};

// The decoder's output, queued until next() hands it out: frames with the gaps and rejections that came
// just before each (those after the last frame wait for the next one).
class Session::QueueSink final : public FrameSink {
 public:
  explicit QueueSink(SessionCounters& counters) : counters_(counters), items_(kQueueCapacity) {}

  void on_frame(const RawFrame& raw) override {
    if (size_ == items_.size()) {
      overflow_ = true;  // cannot happen: feeds are at most kFeedBytes (see kQueueCapacity)
      return;
    }
    Queued& q = items_[size_++];
    // The header and the 3K counts in use (not the whole 64-sensor array: this runs for every frame).
    q.raw.wire_seq = raw.wire_seq;
    q.raw.sequence = raw.sequence;
    q.raw.num_sensors = raw.num_sensors;
    q.raw.sensor_map = raw.sensor_map;
    q.raw.receive_time_ns = raw.receive_time_ns;
    const std::span<const std::int16_t> counts = raw.raw();
    std::copy(counts.begin(), counts.end(), q.raw.counts.begin());
    q.missing = std::exchange(missing_, 0);
    q.rejected = std::exchange(rejected_, 0);
  }
  void on_gap(const SequenceGap& gap) override { missing_ += gap.missing; }
  void on_reject(const Rejection& r) override {
    ++rejected_;
    // Two rejections in a row: the distance between their starts is a whole run (a wrong K shows here).
    if (have_reject_ && r.stream_offset > last_reject_offset_) counters_.reject_spacing = r.stream_offset - last_reject_offset_;
    have_reject_ = true;
    last_reject_offset_ = r.stream_offset;
  }

  bool empty() const noexcept { return head_ == size_; }
  const Queued& pop() noexcept {
    const Queued& q = items_[head_++];
    if (head_ == size_) head_ = size_ = 0;  // the slot stays valid until the next on_frame (after the next fill)
    return q;
  }
  bool overflow() const noexcept { return overflow_; }

 private:
  SessionCounters& counters_;
  std::vector<Queued> items_;
  std::size_t head_ = 0, size_ = 0;
  std::uint64_t missing_ = 0, rejected_ = 0;
  bool have_reject_ = false;
  std::uint64_t last_reject_offset_ = 0;
  bool overflow_ = false;
};

Session::Session(const SessionOptions& options) : options_(options), field_(0) { open(options, nullptr, false); }

Session::Session(std::unique_ptr<Transport> transport, const SessionOptions& options, bool starts_at_frame)
    : options_(options), field_(0) {
  if (!transport) throw Error("Session: no transport given");
  if (!options.source.empty() || options.simulation) throw Error("Session: a transport and a source or simulation given");
  open(options, std::move(transport), starts_at_frame);
}

void Session::open(const SessionOptions& options, std::unique_ptr<Transport> transport, bool starts_at_frame) {
  std::string why;
  SessionOptions checked = options;
  if (transport) checked.source = transport->description();  // stands for the source in the checks
  if (!checked.IsValid(&why)) throw Error(why);
  if (transport) {
    source_.spec = transport->description();
    source_.transport = std::move(transport);
    source_.starts_at_frame = starts_at_frame;
    use_given_array(options);
  } else {
    open_source(options);
  }
  choose_array_and_calibration(options);
  make_stages(options);
  start_ = std::chrono::steady_clock::now();
  last_bytes_ = start_;
}

Session::~Session() = default;

// The array of the options (given, or --array FILE, else the paper's), for sources that bring none.
void Session::use_given_array(const SessionOptions& o) {
  // A several-magnet scene brings its own array (sim::scene_array); the others use the default one.
  if (!o.array && o.array_file.empty() && o.simulation) {
    SensorArray scene_array = sim::scene_array(o.simulation->scene);
    if (scene_array.name != SensorArray::paper_3_plus_5().name) {
      array_ = std::move(scene_array);
      array_origin_ = "the scene's";
      return;
    }
  }
  array_ = o.array ? *o.array : load_array_file(o.array_file);
  array_origin_ = o.array ? "given" : (o.array_file.empty() ? "default" : "--array " + o.array_file);
}

void Session::open_source(const SessionOptions& o) {
  if (o.simulation) {
    use_given_array(o);
    auto sim = std::make_unique<SimulatedSource>(array_, *o.simulation, o.realtime);
    simulation_ = sim.get();
    source_.spec = "--simulate";
    source_.starts_at_frame = true;  // the simulated stream starts at a frame boundary
    source_.simulated_seed = o.simulation->seed;
    source_.device_id = sim::simulated_device_id(o.simulation->seed, o.simulation->noise_ut, o.simulation->rate_hz, array_);
    source_.transport = std::move(sim);
    return;
  }
  SourceOptions so;
  so.realtime = o.realtime;
  so.rate_hz = o.frame_rate_hz;
  so.speed = o.speed;
  so.transport = o.transport;
  source_ = magtrack::open_source(o.source, so);
  if (o.array) {
    array_ = *o.array;
    array_origin_ = "given";
  } else {
    array_ = choose_array(o.array_file, source_, &array_origin_);
  }
}

void Session::choose_array_and_calibration(const SessionOptions& o) {
  if (array_.size() > wire::kMaxSensors)
    throw Error(fmt::format("the array has {} sensors, the wire format carries at most {}", array_.size(), wire::kMaxSensors));
  if (!o.calibrate) return;
  if (o.calibration) {
    calibration_ = *o.calibration;
    calibration_origin_ = "given";
  } else if (simulation_ != nullptr && o.calibration_file.empty()) {
    // The calibration was taken at the reference temperature; the board may run at another.
    calibration_ = sim::exact_calibration(simulation_->wire().array_at_reference());
    calibration_origin_ = "the simulator's exact calibration (at the reference temperature)";
  } else {
    calibration_ = choose_calibration(o.calibration_file, source_, array_, &calibration_origin_, &nominal_);
  }
  if (calibration_.size() != array_.size())
    throw Error(fmt::format("the calibration has {} sensors, the array {}; give the matching SessionOptions::array_file or SessionOptions::calibration_file",
                            calibration_.size(), array_.size()));
  check_rejected_calibration();
}

// A calibration its own quality gates rejected (written with magtrack-calibrate --force) is used only for
// the sensors it accepts, and said so; with none accepted every frame would be invalid: an error.
void Session::check_rejected_calibration() {
  if (calibration_.accepted) return;
  std::string rejected, accepted;
  for (std::size_t k = 0; k < calibration_.size(); ++k) {
    const std::string id = std::to_string(calibration_.ids.empty() ? static_cast<int>(k) : calibration_.ids[k]);
    std::string& list = calibration_.sensors[k].accepted ? accepted : rejected;
    list += (list.empty() ? "" : ", ") + id;
  }
  const auto n_accepted = static_cast<std::size_t>(
      std::count_if(calibration_.sensors.begin(), calibration_.sensors.end(), [](const auto& s) { return s.accepted; }));
  // The 9-parameter fit needs 3 sensors (9 field components) at the least.
  if (n_accepted < 3)
    throw Error(fmt::format("the calibration ({}) was rejected by its quality gates and accepts {} sensor{} ({}), too "
                            "few for a fit (3 at the least), so every frame would be invalid: calibrate again "
                            "(docs/calibrate.md)",
                            calibration_origin_, n_accepted, n_accepted == 1 ? "" : "s",
                            accepted.empty() ? std::string("none") : accepted));
  calibration_warning_ = fmt::format(
      "the calibration ({}) was rejected by its quality gates: using only its accepted sensors {} (rejected: {})",
      calibration_origin_, accepted, rejected);
}

void Session::make_stages(const SessionOptions& o) {
  // Decoder: a live device's K and map (checked against the array and the calibration), else the array's.
  DecoderOptions dopt;
  if (source_.device != nullptr && o.calibrate) {
    dopt = device_decoder_options(source_.device->sensor_map(), array_, calibration_, o.num_sensors);
  } else if (source_.device != nullptr) {
    dopt.num_sensors = source_.device->sensor_map().num_sensors;
    dopt.sensor_map = source_.device->sensor_map().map;
  } else if (!o.calibrate && o.num_sensors == 0 && o.sensors_from_stream) {
    dopt.num_sensors = 0;  // decode-only with nothing said: K from the stream
  } else {
    dopt = array_decoder_options(array_, o.num_sensors);
  }
  dopt.aligned_start = source_.starts_at_frame;
  decoder_options_ = dopt;
  decoder_ = std::make_unique<FrameDecoder>(dopt);
  queue_ = std::make_unique<QueueSink>(counters_);

  // Temperature: given, the simulated board's, or a live device's (asked before the stream started).
  double temperature = o.temperature_c;
  if (!std::isfinite(temperature) && simulation_ != nullptr) temperature = simulation_->wire().array().temperature_c;
  if (!std::isfinite(temperature) && source_.device != nullptr && o.calibrate) {
    if (source_.device->start_temperature_c()) temperature = *source_.device->start_temperature_c();
    watch_ = std::make_unique<TemperatureWatch>(
        *source_.device, std::chrono::milliseconds(std::llround(o.temperature_interval_s * 1000.0)));
  }
  temperature_ = check_temperature(calibration_, temperature);

  if (o.calibrate) field_ = FieldFrame(array_.size());
  field_.temperature_c = temperature;
  if (o.track) {
    if (o.tracker) {
      tracker_options_ = *o.tracker;
    } else {
      // Noise model: the sensor noise (given, the simulation's, else the paper sensor's 0.15 uT) plus the
      // quantisation step (1 LSB, uniform: LSB / sqrt 12).
      const double lsb_t = 1e-6 / calibration_.lsb_per_ut;
      const double noise_ut = o.noise_model_ut > 0.0 ? o.noise_model_ut : (o.simulation ? o.simulation->noise_ut : defaults::kNoiseSigma * 1e6);
      tracker_options_.fit.noise_sigma = std::sqrt(std::pow(noise_ut * 1e-6, 2) + lsb_t * lsb_t / 12.0);
      tracker_options_.max_chi2_per_dof = o.max_chi2_dof;
      tracker_options_.fit.magnets = o.magnet_models;
      tracker_options_.motion = o.motion;
    }
    std::string why;
    if (!tracker_options_.IsValid(array_.size(), &why)) throw Error(fmt::format("tracker options: {}", why));
    if (o.magnets > 1) {
      MultiTrackerOptions mo;
      mo.tracker = tracker_options_;
      // The magnet count is chosen by the chi-square test: a loose fixed threshold would keep wrong
      // minima at close passes and drop magnets the data need (max_chi2_dof is for one magnet).
      if (!o.tracker) mo.tracker.max_chi2_per_dof = 0.0;
      mo.max_magnets = o.magnets;
      if (!mo.IsValid(array_.size(), &why)) throw Error(fmt::format("SessionOptions::magnets {}: {}", o.magnets, why));
      multi_ = std::make_unique<MultiTracker>(array_, mo);
    } else {
      tracker_ = std::make_unique<Tracker>(array_, tracker_options_);
    }
  }

  // Reads: small and flushed for sources someone waits on, large for files.
  const bool waited_on = source_.live || o.realtime || source_.spec == "-" || simulation_ != nullptr;
  buffer_.resize(o.read_bytes != 0 ? o.read_bytes : (waited_on ? 4096 : 256 * 1024));
  paced_ = source_.live || o.realtime || source_.spec == "-";
  timeout_ = o.busy_poll ? std::chrono::microseconds(0) : o.read_wait;
  if (simulation_ != nullptr) options_.frame_rate_hz = o.simulation->rate_hz;
}

void Session::finish(SessionEnd why, std::string message) noexcept {
  if (end_ != SessionEnd::kRunning) return;
  end_ = why;
  end_message_ = std::move(message);
  if (end_message_.empty()) end_message_ = to_string(why);  // short: no allocation
}

void Session::spin_pause() noexcept {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#elif defined(__aarch64__)
  asm volatile("yield");
#endif
}

void Session::poll_temperature() noexcept {
  if (!watch_) return;
  if (const std::optional<double> t = watch_->poll(std::chrono::steady_clock::now())) {
    temperature_ = check_temperature(calibration_, *t);
    field_.temperature_c = *t;
  }
}

bool Session::read_once() noexcept {
  const std::uint64_t before_ns = paced_ ? steady_now_ns() : 0;
  const ReadResult r = source_.transport->read(buffer_, timeout_);
  if (paced_) counters_.wait_ns += steady_now_ns() - before_ns;
  if (r.bytes > 0) {
    ++counters_.reads;
    if (observer_ != nullptr) observer_->on_bytes(std::span<const std::uint8_t>(buffer_.data(), r.bytes), r.receive_time_ns);
    read_len_ = r.bytes;
    feed_pos_ = 0;
    read_time_ns_ = r.receive_time_ns;
  } else {
    ++counters_.empty_reads;
    if (observer_ != nullptr) observer_->on_idle();
    if (options_.busy_poll && r.status == ReadStatus::kTimeout) spin_pause();
  }
  poll_temperature();
  watch_silence(r.bytes > 0);
  if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) {
    source_done_ = true;
    source_status_ = r.status;
  }
  return r.bytes > 0;
}

// The observer runs inside noexcept reads: whatever it throws (a failed write to stderr) is dropped.
void Session::notify_silence(bool silent, double silent_s) noexcept {
  try {
    if (silent) silence_observer_->on_silence(silent_s);
    else silence_observer_->on_resumed(silent_s);
  } catch (...) {
  }
}

// A live device streams continuously: bytes that stop coming are reported (warning, then the end).
void Session::watch_silence(bool got_bytes) noexcept {
  if (!source_.live || (options_.silence_warning_s <= 0.0 && options_.silence_timeout_s <= 0.0)) return;
  const auto now = std::chrono::steady_clock::now();
  const double silent_s = std::chrono::duration<double>(now - last_bytes_).count();
  if (got_bytes) {
    if (silent_) {
      silent_ = false;
      counters_.longest_silence_s = std::max(counters_.longest_silence_s, silent_s);
      if (silence_observer_ != nullptr) notify_silence(false, silent_s);
    }
    last_bytes_ = now;
    return;
  }
  if (silent_) counters_.longest_silence_s = std::max(counters_.longest_silence_s, silent_s);
  // Warned at the first of the two (a timeout shorter than the warning still warns before it ends the run).
  const double warn_s = options_.silence_warning_s > 0.0 && (options_.silence_timeout_s <= 0.0 ||
                                                             options_.silence_warning_s < options_.silence_timeout_s)
                            ? options_.silence_warning_s
                            : options_.silence_timeout_s;
  if (!silent_ && silent_s >= warn_s) {
    silent_ = true;
    ++counters_.silences;
    counters_.longest_silence_s = std::max(counters_.longest_silence_s, silent_s);
    if (silence_observer_ != nullptr) notify_silence(true, silent_s);
  }
  if (options_.silence_timeout_s > 0.0 && silent_s >= options_.silence_timeout_s) {
    try {
      finish(SessionEnd::kSourceFailed,
             fmt::format("{}: no data for {:.1f} s (the silence timeout)", source_.transport->description(), silent_s));
    } catch (const std::exception&) {
      finish(SessionEnd::kSourceFailed);
    }
  }
}

// A live device never ends its stream by itself: its end is a failure, as is an I/O error anywhere.
void Session::end_of_source() noexcept {
  const bool failed = source_status_ == ReadStatus::kDisconnected || source_.live ||
                      (simulation_ != nullptr && !simulation_->failure().empty());
  if (!failed) {
    finish(SessionEnd::kEndOfStream);
    return;
  }
  try {
    const std::string what = source_.transport->description();
    if (simulation_ != nullptr && !simulation_->failure().empty())
      finish(SessionEnd::kSourceFailed, what + ": " + simulation_->failure());
    else if (source_status_ == ReadStatus::kDisconnected)
      finish(SessionEnd::kSourceFailed, what + ": the source failed mid-stream");
    else
      finish(SessionEnd::kSourceFailed, what + ": the device's stream ended (a live device never ends it by itself)");
  } catch (const std::exception&) {
    finish(SessionEnd::kSourceFailed);
  }
}

// Decodes until a frame is queued or the session ends. The bytes in hand are decoded before a stop or an
// end of the source is acted on, so nothing read is lost.
bool Session::fill() noexcept {
  while (queue_->empty()) {
    if (end_ != SessionEnd::kRunning) return false;
    if (feed_pos_ < read_len_) {
      const std::size_t n = std::min(kFeedBytes, read_len_ - feed_pos_);
      decoder_->feed(std::span<const std::uint8_t>(buffer_.data() + feed_pos_, n), *queue_, read_time_ns_);
      feed_pos_ += n;
      if (queue_->overflow()) finish(SessionEnd::kSourceFailed, "internal error: the decoded-frame queue overflowed");
      continue;
    }
    if (source_done_) {
      end_of_source();
      return false;
    }
    if (stop_requested_.load(std::memory_order_relaxed)) {
      finish(SessionEnd::kStopped);
      return false;
    }
    if (options_.max_duration_s > 0.0 &&
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count() >= options_.max_duration_s) {
      finish(SessionEnd::kTimeLimit);
      return false;
    }
    read_once();
  }
  return true;
}

const SessionFrame* Session::next() noexcept {
  if (end_ != SessionEnd::kRunning) return nullptr;
  if (stop_requested_.load(std::memory_order_relaxed)) {
    finish(SessionEnd::kStopped);
    return nullptr;
  }
  if (options_.max_frames != 0 && counters_.frames >= options_.max_frames) {
    finish(SessionEnd::kFrameLimit);
    return nullptr;
  }
  if (!fill()) return nullptr;
  process(queue_->pop());
  frame_.end_of_burst = queue_->empty() && feed_pos_ >= read_len_;
  return &frame_;
}

void Session::process(const Queued& q) noexcept {
  const RawFrame& raw = q.raw;
  frame_ = SessionFrame{};
  frame_.raw = &raw;
  frame_.missing_before = q.missing;
  frame_.rejected_before = q.rejected;
  frame_.recalibrate = temperature_.recalibrate();
  ++counters_.frames;
  if (options_.frame_rate_hz > 0.0) {
    frame_.time_s = static_cast<double>(raw.sequence) / options_.frame_rate_hz;  // device time from the frame counter
  } else {
    if (!have_first_time_) {
      have_first_time_ = true;
      first_time_ns_ = raw.receive_time_ns;
    }
    frame_.time_s = raw.receive_time_ns >= first_time_ns_ ? static_cast<double>(raw.receive_time_ns - first_time_ns_) * 1e-9
                                                          : -static_cast<double>(first_time_ns_ - raw.receive_time_ns) * 1e-9;
  }
  if (!options_.calibrate) return;
  calibration_.apply(raw, field_, temperature_.reading_c);  // a compensated calibration follows the board
  field_.time = frame_.time_s;
  field_.temperature_c = temperature_.reading_c;
  std::size_t valid = 0;
  for (std::uint8_t v : field_.valid) valid += v != 0 ? 1u : 0u;
  frame_.excluded_readings = field_.size() - valid;
  counters_.excluded_readings += frame_.excluded_readings;
  frame_.field = &field_;
  if (multi_) {
    process_multi();
    return;
  }
  if (!tracker_) return;

  const auto t0 = options_.fit_timing ? std::chrono::steady_clock::now() : std::chrono::steady_clock::time_point{};
  const Pose& pose = tracker_->update(field_);
  if (options_.fit_timing) {
    frame_.fit_us = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    if (pose.status != TrackStatus::kInvalidFrame) counters_.fit_us.add(frame_.fit_us);
  }
  frame_.pose = &pose;
  if (simulation_ == nullptr) return;

  // The simulation's truth: position error of a converged pose, and the bound there.
  frame_.truth = simulation_->truth(raw.sequence);
  if (frame_.truth == nullptr || frame_.truth->dipoles.empty()) return;
  DipoleState truth_state;
  truth_state.num_dipoles = 1;
  truth_state.dipoles[0] = frame_.truth->dipoles[0];
  truth_state.background = frame_.truth->background;
  if (tracker_->fit().cramer_rao_bound(truth_state, &bound_, field_.valid))
    frame_.crb_mm = bound_.dipoles[0].sigma_position.norm() * 1e3;
  if (pose.fit.num_dipoles >= 1 && pose.status != TrackStatus::kInvalidFrame)
    frame_.error_mm = (pose.fit.dipoles[0].position - truth_state.dipoles[0].position).norm() * 1e3;
  if (pose.ok() && std::isfinite(frame_.error_mm)) {
    counters_.squared_error_sum_mm2 += frame_.error_mm * frame_.error_mm;
    ++counters_.error_count;
    if (pose.motion.valid) {
      counters_.filtered_squared_error_sum_mm2 += (pose.motion.position - truth_state.dipoles[0].position).squaredNorm() * 1e6;
      ++counters_.filtered_error_count;
    }
    if (std::isfinite(frame_.crb_mm)) {
      counters_.bound_sum_mm += frame_.crb_mm;
      ++counters_.bound_count;
    }
  }
}

// Several magnets: the MultiTracker's pose; with the simulation's truth, each identity matched to a truth
// magnet (the assignment of least total position error), its error and its joint Cramer-Rao bound.
void Session::process_multi() noexcept {
  const auto t0 = options_.fit_timing ? std::chrono::steady_clock::now() : std::chrono::steady_clock::time_point{};
  const MultiPose& pose = multi_->update(field_);
  if (options_.fit_timing) {
    frame_.fit_us = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
    if (pose.status != TrackStatus::kInvalidFrame) counters_.fit_us.add(frame_.fit_us);
  }
  frame_.poses = &pose;
  const double nan = std::nan("");
  frame_.magnet_truth.fill(-1);
  frame_.magnet_error_mm.fill(nan);
  frame_.magnet_crb_mm.fill(nan);
  if (simulation_ == nullptr) return;
  frame_.truth = simulation_->truth(frame_.raw->sequence);
  if (frame_.truth == nullptr || frame_.truth->dipoles.empty()) return;
  const sim::SceneState& t = *frame_.truth;
  const int n_truth = static_cast<int>(t.dipoles.size());
  const int n_slots = multi_->options().max_magnets;
  // Identities in the model, matched to truth magnets: exhaustive over injective maps (<= 4! of them).
  std::array<int, kMaxDipoles> best{-1, -1, -1, -1}, cur{-1, -1, -1, -1};
  std::array<bool, kMaxDipoles> used{};
  double best_cost = std::numeric_limits<double>::infinity();
  auto search = [&](auto&& self, int i, double acc) -> void {
    if (acc >= best_cost) return;
    if (i >= n_slots || i >= kMaxDipoles) {
      best_cost = acc;
      best = cur;
      return;
    }
    const MagnetTrack& m = pose.magnets[static_cast<std::size_t>(i)];
    if (!m.ok()) {
      cur[static_cast<std::size_t>(i)] = -1;
      self(self, i + 1, acc);
      return;
    }
    bool any = false;
    for (int j = 0; j < std::min(n_truth, kMaxDipoles); ++j) {
      if (used[static_cast<std::size_t>(j)]) continue;
      any = true;
      used[static_cast<std::size_t>(j)] = true;
      cur[static_cast<std::size_t>(i)] = j;
      self(self, i + 1, acc + (m.estimate.position - t.dipoles[static_cast<std::size_t>(j)].position).squaredNorm());
      used[static_cast<std::size_t>(j)] = false;
    }
    if (!any) {
      cur[static_cast<std::size_t>(i)] = -1;
      self(self, i + 1, acc);
    }
  };
  search(search, 0, 0.0);
  frame_.magnet_truth = best;
  // The joint bound of every truth magnet (when the tracker has a fit of that many).
  bool have_bound = false;
  if (n_truth <= n_slots) {
    DipoleState truth_state;
    truth_state.num_dipoles = n_truth;
    for (int j = 0; j < n_truth; ++j) truth_state.dipoles[static_cast<std::size_t>(j)] = t.dipoles[static_cast<std::size_t>(j)];
    truth_state.background = t.background;
    have_bound = multi_->fit(n_truth).cramer_rao_bound(truth_state, &bound_, field_.valid);
  }
  for (int i = 0; i < n_slots; ++i) {
    const auto iu = static_cast<std::size_t>(i);
    const int j = best[iu];
    if (j < 0) continue;
    const auto ju = static_cast<std::size_t>(j);
    frame_.magnet_error_mm[iu] = (pose.magnets[iu].estimate.position - t.dipoles[ju].position).norm() * 1e3;
    if (have_bound) frame_.magnet_crb_mm[iu] = bound_.dipoles[ju].sigma_position.norm() * 1e3;
    if (!std::isfinite(frame_.magnet_error_mm[iu])) continue;
    counters_.magnet_squared_error_sum_mm2[iu] += frame_.magnet_error_mm[iu] * frame_.magnet_error_mm[iu];
    ++counters_.magnet_error_count[iu];
    if (std::isfinite(frame_.magnet_crb_mm[iu])) {
      counters_.magnet_squared_bound_sum_mm2[iu] += frame_.magnet_crb_mm[iu] * frame_.magnet_crb_mm[iu];
      ++counters_.magnet_bound_count[iu];
    }
  }
}

std::optional<std::string> Session::no_frames_reason() const {
  const DecoderCounters& c = decoder_->counters();
  if (c.frames_accepted != 0) return std::nullopt;
  if (c.bytes_fed == 0) {
    if (end_ != SessionEnd::kEndOfStream) return std::nullopt;
    return fmt::format("{}: no data to decode ({})", source_.spec,
                       source_.recording != nullptr
                           ? "the recording holds no data: header only, or every record damaged; replay --info "
                             "describes it"
                           : "the source is empty");
  }
  std::string hint;
  const std::uint64_t run = counters_.reject_spacing;
  if (c.rejected_wrong_length > 0 && run >= 11 && (run - 5) % 6 == 0 && (run - 5) / 6 != decoder_->num_sensors())
    hint = fmt::format("; its runs are {} bytes long, frames of K = {} sensors, but K = {} was expected "
                       "(SessionOptions::array_file or SessionOptions::num_sensors)",
                       run, (run - 5) / 6, decoder_->num_sensors());
  else
    hint = "; is it a stream of binary frames (docs/protocol.md)? a recording is read with rec:FILE";
  return fmt::format("{}: no frame could be decoded from {} bytes ({} runs rejected){}", source_.spec, c.bytes_fed,
                     c.frames_rejected(), hint);
}

std::string Session::temperature_readings() const { return watch_ ? watch_->describe() : std::string(); }

}  // namespace magtrack
