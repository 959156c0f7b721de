#include "record.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>
#include <vector>

#include <magtrack/calibration_file.hpp>
#include <magtrack/error.hpp>
#include <magtrack/file_transport.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/recording.hpp>
#include <magtrack/session.hpp>
#include <magtrack/sim_device.hpp>
#include <magtrack/version.hpp>

#include <magtrack/files.hpp>

#include "live_line.hpp"
#include "output.hpp"
#include "track.hpp"

namespace magtrack::cli {
namespace {

std::string read_text(const std::string& path, const char* what) {
  try {
    return read_regular_file(path, kMaxJsonFileBytes, what);
  } catch (const Error& e) {
    throw UsageError(fmt::format("--calibration: {}", e.what()));
  }
}

RecordingWriter open_writer(const std::string& path, const RecordingMetadata& meta, const RecordingWriterOptions& options) {
  try {
    return RecordingWriter(path, meta, options);
  } catch (const Error& e) {
    if (e.kind() == ErrorKind::kInvalidInput) throw UsageError(e.what());
    throw RuntimeFailure(e.what());
  }
}

std::int64_t unix_now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
}

void print_writer_summary(const RecordingWriter& w, const std::string& path) {
  const RecordingWriterCounters& c = w.counters();
  fmt::print(stderr, "  recording {} chunks, {} bytes -> {} ({} bytes on disk, {} writes)\n", c.chunks, c.bytes, path,
             c.file_bytes, c.flushes);
}

// The recording's writer as the session's byte observer: every byte read is recorded, from the first
// on; a writer that fails stops the session.
class RecordingObserver final : public ByteObserver {
 public:
  RecordingObserver(RecordingWriter& writer, Session& session) : writer_(writer), session_(session) {}
  void on_bytes(std::span<const std::uint8_t> bytes, std::uint64_t receive_time_ns) override {
    if (!writer_.add(bytes, receive_time_ns)) session_.stop();
  }
  void on_idle() override {
    if (!writer_.poll()) session_.stop();
  }

 private:
  RecordingWriter& writer_;
  Session& session_;
};

SessionOptions record_session_options(const RecordConfig& cfg) {
  SessionOptions o;
  o.calibrate = false;
  o.track = false;
  o.realtime = cfg.realtime;
  o.max_duration_s = cfg.duration_s;
  if (cfg.simulate) {
    o.simulation = simulation_of(cfg);
  } else {
    o.source = cfg.source;
    o.frame_rate_hz = cfg.rate_hz;
    o.max_frames = cfg.frames;
    // The decoder only counts frames here (the recording keeps the raw bytes), so K is the one given or
    // the one the stream shows: a device with fewer sensors than the array must not stall --frames.
    o.num_sensors = cfg.sensors;
    o.sensors_from_stream = true;
    o.silence_warning_s = cfg.timeout_ms * 1e-3;
    o.silence_timeout_s = cfg.silence_timeout_s;
  }
  o.array_file = cfg.array_file;
  return o;
}

// The header: what the source is, its geometry and a calibration, when known. A simulated source (the
// in-process array, a sim: board fed by the synthetic model) stores its exact calibration and an
// identity that names its seed, so the recording tracks as well as the live source.
RecordingMetadata record_metadata(const RecordConfig& cfg, const Session& s) {
  const Source& src = s.source();
  RecordingMetadata meta;
  meta.software = std::string("magtrack-cli ") + library_version();
  meta.note = cfg.note;
  if (!cfg.calibration_file.empty()) {
    meta.calibration_json = read_text(cfg.calibration_file, "calibration file");
    try {
      static_cast<void>(calibration_from_json(meta.calibration_json));  // stored as given, once it is valid
    } catch (const Error& e) {
      throw UsageError(fmt::format("--calibration {}: {} (docs/calibration.md)", cfg.calibration_file, e.what()));
    }
  }
  meta.device_id = !cfg.device_id.empty() ? cfg.device_id : src.device_id;
  meta.transport = src.recording != nullptr && !src.recording->transport.empty() ? src.recording->transport
                                                                               : src.transport->description();
  if (src.recording != nullptr && cfg.array_file.empty()) meta.geometry_json = src.recording->geometry_json;
  else if (!cfg.array_file.empty() || src.simulated_seed) meta.geometry_json = s.array().to_json();
  if (meta.calibration_json.empty() && src.recording != nullptr) meta.calibration_json = src.recording->calibration_json;
  if (meta.calibration_json.empty() && src.simulated_seed)
    meta.calibration_json = calibration_to_json(
        sim::exact_calibration(sim::SyntheticArray::with_random_errors(s.array(), *src.simulated_seed)));
  meta.start_unix_ns = unix_now_ns();
  meta.start_steady_ns = steady_now_ns();
  meta.starts_at_frame = src.starts_at_frame;
  return meta;
}

// record's progress: frames of --frames, else the time of --duration, else the frames so far. Checked per
// frame by a countdown (ProgressLine::tick), the clock read rarely.
class RecordProgress {
 public:
  RecordProgress(const RecordConfig& cfg, const Session& s)
      : session_(s),
        by_time_(cfg.frames == 0 && cfg.duration_s > 0.0),
        total_(cfg.frames != 0 ? static_cast<double>(cfg.frames) : cfg.duration_s),
        start_(std::chrono::steady_clock::now()),
        line_(progress_wanted(cfg.progress, cfg.quiet), "record",
              by_time_ ? ProgressLine::Unit::kSeconds : ProgressLine::Unit::kCount, "frames") {}
  ~RecordProgress() {
    // A run that reached its --frames or --duration is complete: the session's clock, which ended it,
    // started before this one.
    const SessionEnd end = session_.end();
    const bool reached = end == SessionEnd::kFrameLimit || end == SessionEnd::kTimeLimit;
    line_.set_final(reached && total_ > 0.0 ? total_ : done(), total_);
    line_.finish();
  }
  RecordProgress(const RecordProgress&) = delete;
  RecordProgress& operator=(const RecordProgress&) = delete;
  void tick() {
    if (line_.tick()) line_.update(done(), total_);
  }
  ProgressLine& line() { return line_; }

 private:
  double done() const {
    if (!by_time_) return static_cast<double>(session_.counters().frames);
    return std::min(std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count(), total_);
  }
  const Session& session_;
  bool by_time_;
  double total_;  // 0: not known
  std::chrono::steady_clock::time_point start_;
  ProgressLine line_;
};

}  // namespace

int run_record(const RecordConfig& cfg) {
  if (cfg.output.empty()) throw UsageError("record: give the recording file with -o FILE");
  if (cfg.simulate == !cfg.source.empty())
    throw UsageError("record: give either a source (rec:FILE, file:FILE, -, a device) or --simulate");
  if (cfg.duration_s < 0.0 || !std::isfinite(cfg.duration_s)) throw UsageError("--duration: must be >= 0 seconds");
  if (cfg.flush_ms <= 0) throw UsageError("--flush-ms: must be a positive number of milliseconds");
  if (cfg.simulate && cfg.frames == 0 && cfg.duration_s == 0.0 && !cfg.realtime)
    throw UsageError("record --simulate: give --frames N or --duration S (the simulator never ends)");

  check_output(cfg.output, cfg.force, {cfg.source}, {cfg.array_file, cfg.calibration_file});
  const std::unique_ptr<Session> session = open_session(record_session_options(cfg));
  Session& s = *session;
  const RecordingMetadata meta = record_metadata(cfg, s);
  RecordingWriterOptions wopt;
  wopt.flush_interval = std::chrono::milliseconds(cfg.flush_ms);
  wopt.overwrite = cfg.force ? Overwrite::kReplace : Overwrite::kRefuse;
  RecordingWriter writer = open_writer(cfg.output, meta, wopt);
  RecordingObserver observer(writer, s);
  s.set_byte_observer(&observer);
  SilenceWarner silence(s.source().spec, cfg.timeout_ms, cfg.quiet);
  s.set_silence_observer(&silence);
  InterruptScope interrupt(&s);
  {
    RecordProgress progress(cfg, s);
    silence.set_progress_line(&progress.line());
    s.run([&progress](const SessionFrame&) { progress.tick(); });
    silence.set_progress_line(nullptr);
  }
  if (s.end() == SessionEnd::kSourceFailed) writer.add_event("disconnected", steady_now_ns());
  const bool ok = writer.close();
  if (!cfg.quiet) {
    const DecoderCounters& c = s.decoder_counters();
    fmt::print(stderr, "magtrack-cli record {}: {} frames decoded ({} rejected, {} missing){}\n", s.source().spec,
               c.frames_accepted, c.frames_rejected(), c.frames_missing, InterruptScope::interrupted() ? " (interrupted)" : "");
    print_writer_summary(writer, cfg.output);
    if (s.source().reader != nullptr) fmt::print(stderr, "  source    {}\n", s.source().reader->stats().describe());
    SilenceWarner::print_summary(s);
  }
  if (!ok) throw RuntimeFailure(fmt::format("{}; the recording holds what was written before", writer.error()));
  if (s.end() == SessionEnd::kSourceFailed)
    throw RuntimeFailure(fmt::format("{}; the recording holds everything before it", s.end_message()));
  if (const std::optional<std::string> why = s.no_frames_reason())
    throw UsageError(fmt::format("{}; the recording '{}' holds the bytes read", *why, cfg.output));
  return 0;
}

int run_replay(const ReplayConfig& cfg) {
  ReplayOptions ro;
  ro.realtime = cfg.realtime;
  ro.speed = cfg.speed;
  if (!ro.IsValid()) throw UsageError("--speed: must be a positive number (1: as recorded)");
  std::string path = cfg.recording;
  if (path.starts_with("rec:")) path = path.substr(4);
  if (!cfg.info) check_output(cfg.output, cfg.force, {}, {path});
  std::unique_ptr<RecordingReplay> replay;
  try {
    replay = std::make_unique<RecordingReplay>(path, ro);
  } catch (const Error& e) {
    throw UsageError(e.what());
  }
  std::FILE* out = nullptr;
  std::unique_ptr<OutputFile> output;
  if (!cfg.info) {
    if (cfg.output == "-" && isatty(STDOUT_FILENO) != 0)
      throw UsageError("replay writes the recorded bytes (binary) to stdout, which is a terminal; redirect it, give "
                       "-o FILE, or use --info to describe the recording");
    output = std::make_unique<OutputFile>(cfg.output, cfg.force);
    out = output->get();
  }
  std::vector<std::uint8_t> buf(kRecordingMaxChunkBytes);
  std::uint64_t first = 0, last_time = 0, latest = 0, chunks = 0, backwards = 0;
  for (;;) {
    const ReadResult r = replay->read(buf, std::chrono::milliseconds(100));
    if (r.status == ReadStatus::kEnd) break;
    if (r.bytes == 0) continue;
    if (chunks == 0) first = latest = r.receive_time_ns;
    if (chunks > 0 && r.receive_time_ns < last_time) ++backwards;  // a clock step or a damaged file
    last_time = r.receive_time_ns;
    latest = std::max(latest, last_time);
    ++chunks;
    if (out != nullptr) {
      std::fwrite(buf.data(), 1, r.bytes, out);
      if (cfg.realtime) std::fflush(out);
    }
  }
  if (output) output->finish();
  const RecordingMetadata& m = replay->metadata();
  const RecordingReadStats& s = replay->reader().stats();
  if (!cfg.quiet || cfg.info) {
    // The header's text is the file's, not ours: printed with control characters escaped.
    fmt::print(stderr, "magtrack-cli replay {}: format {}.{}, written by {}\n", printable(path), m.version_major,
               m.version_minor, m.software.empty() ? std::string("?") : printable(m.software));
    fmt::print(stderr, "  device    {}\n", m.device_id.empty() ? std::string("(unknown)") : printable(m.device_id));
    fmt::print(stderr, "  transport {}\n", m.transport.empty() ? std::string("(unknown)") : printable(m.transport));
    fmt::print(stderr, "  geometry  {}; calibration {}\n",
               m.geometry_json.empty() ? std::string("none") : fmt::format("{} bytes of JSON", m.geometry_json.size()),
               m.calibration_json.empty() ? std::string("none") : fmt::format("{} bytes of JSON", m.calibration_json.size()));
    if (!m.note.empty()) fmt::print(stderr, "  note      {}\n", printable(m.note, 1000));
    fmt::print(stderr, "  content   {}; {:.3f} s recorded{}\n", s.describe(),
               static_cast<double>(latest - first) * 1e-9,
               backwards == 0 ? std::string() : fmt::format(" (the time goes backwards {} times)", backwards));
    if (const TransportCounters tc = replay->counters(); tc.waits_capped > 0)
      fmt::print(stderr, "  pacing    the recorded time jumped ahead {} times: waited {} ms each, skipped {:.3g} s\n",
                 tc.waits_capped, ro.max_wait.count(), tc.skipped_s);
    if (out != nullptr && cfg.output != "-") fmt::print(stderr, "  output    {} bytes -> {}\n", s.bytes, cfg.output);
  }
  return 0;
}

namespace {

SessionOptions stream_session_options(const StreamConfig& cfg) {
  SessionOptions o;
  o.source = cfg.source;
  o.calibrate = cfg.field || !cfg.calibration_file.empty();
  o.track = false;
  o.calibration_file = cfg.calibration_file;
  o.array_file = cfg.array_file;
  o.num_sensors = cfg.sensors;
  o.frame_rate_hz = cfg.rate_hz;
  o.realtime = cfg.realtime;
  o.speed = cfg.speed;
  o.max_frames = cfg.frames;
  o.silence_warning_s = cfg.timeout_ms * 1e-3;
  o.silence_timeout_s = cfg.silence_timeout_s;
  return o;
}

// One row of a frame: raw counts, or the field in uT (nan for an invalid reading).
void stream_row(const SessionFrame& f, std::vector<double>& values) {
  values.clear();
  values.push_back(f.time_s);
  values.push_back(static_cast<double>(f.raw->sequence));
  if (f.field != nullptr) {
    const FieldFrame& frame = *f.field;
    for (std::size_t k = 0; k < frame.size(); ++k)
      for (Eigen::Index i = 0; i < 3; ++i)
        values.push_back(frame.valid[k] != 0 ? frame.field(i, static_cast<Eigen::Index>(k)) * 1e6 : std::nan(""));
  } else {
    for (std::int16_t c : f.raw->raw()) values.push_back(c);
  }
  values.push_back(static_cast<double>(f.missing_before));
  values.push_back(static_cast<double>(f.rejected_before));
}

}  // namespace

int run_stream(const StreamConfig& cfg) {
  check_output(cfg.output, cfg.force, {cfg.source}, {cfg.array_file, cfg.calibration_file});
  const std::unique_ptr<Session> session = open_session(stream_session_options(cfg));
  Session& s = *session;
  const bool field = cfg.field || !cfg.calibration_file.empty();
  if (s.nominal_calibration() && !cfg.quiet)
    fmt::print(stderr, "magtrack-cli: warning: no calibration for {}; using a {}\n", s.source().spec, s.calibration_origin());
  if (!s.calibration_warning().empty() && !cfg.quiet)
    fmt::print(stderr, "magtrack-cli: warning: {}\n", s.calibration_warning());
  OutputFile output(cfg.output, cfg.force);
  RowWriter writer(output.get(), cfg.format, stream_columns(field ? s.array().size() : s.decoder_options().num_sensors, field));
  std::vector<double> values;
  values.reserve(3 * wire::kMaxSensors + 4);
  const bool flush_rows = s.source().live || cfg.realtime || s.source().spec == "-";
  SilenceWarner silence(s.source().spec, cfg.timeout_ms, cfg.quiet);
  s.set_silence_observer(&silence);
  InterruptScope interrupt(&s);
  s.run([&](const SessionFrame& f) {
    stream_row(f, values);
    writer.write(std::span<const double>(values), std::span<const std::string_view>());
    if (flush_rows && f.end_of_burst) writer.flush();
  });
  writer.flush();
  output.finish();
  if (!cfg.quiet) {
    const DecoderCounters& c = s.decoder_counters();
    fmt::print(stderr, "magtrack-cli stream {}: {} rows ({}), {} frames decoded, {} rejected, {} missing in {} gaps\n",
               s.source().spec, writer.rows(), field ? "field, uT; calibration: " + s.calibration_origin() : std::string("raw counts"),
               c.frames_accepted, c.frames_rejected(), c.frames_missing, c.gaps);
    if (s.source().reader != nullptr) fmt::print(stderr, "  source    {}\n", s.source().reader->stats().describe());
    SilenceWarner::print_summary(s);
  }
  if (s.end() == SessionEnd::kSourceFailed)
    throw RuntimeFailure(fmt::format("{}; the {} rows before it were written", s.end_message(), writer.rows()));
  if (const std::optional<std::string> why = s.no_frames_reason()) throw UsageError(*why);
  return 0;
}

}  // namespace magtrack::cli
