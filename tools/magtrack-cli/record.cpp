#include "record.hpp"

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <thread>
#include <vector>

#include <magtrack/calibration_file.hpp>
#include <magtrack/error.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/recording.hpp>
#include <magtrack/version.hpp>

#include "exact_calibration.hpp"
#include "pipeline.hpp"
#include "sim_wire.hpp"
#include "source.hpp"
#include "track.hpp"

namespace magtrack::cli {
namespace {

volatile std::sig_atomic_t g_stop = 0;
extern "C" void on_sigint_record(int) { g_stop = 1; }

class InterruptScope {
 public:
  InterruptScope() {
    g_stop = 0;
    previous_ = std::signal(SIGINT, on_sigint_record);
  }
  ~InterruptScope() { std::signal(SIGINT, previous_); }
  InterruptScope(const InterruptScope&) = delete;
  InterruptScope& operator=(const InterruptScope&) = delete;

 private:
  void (*previous_)(int) = nullptr;
};

std::string read_text(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw UsageError(fmt::format("{} {}: cannot read it", what, path));
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::int64_t unix_now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
}

void check_positive(double x, const char* option) {
  if (!(x > 0.0) || !std::isfinite(x)) throw UsageError(fmt::format("{} {}: must be a positive number", option, x));
}

// Counts decoded frames (and what the decoder rejects) while recording; nothing is converted.
struct CountingSink final : FrameSink {
  std::uint64_t frames = 0;
  void on_frame(const RawFrame&) override { ++frames; }
  void on_gap(const SequenceGap&) override {}
};

void print_writer_summary(const RecordingWriter& w, const std::string& path) {
  const RecordingWriterCounters& c = w.counters();
  fmt::print(stderr, "  recording {} chunks, {} bytes -> {} ({} bytes on disk, {} writes)\n", c.chunks, c.bytes, path,
             c.file_bytes, c.flushes);
}

}  // namespace

int run_record(const RecordConfig& cfg) {
  if (cfg.output.empty()) throw UsageError("record: give the recording file with -o FILE");
  if (cfg.simulate == !cfg.source.empty())
    throw UsageError("record: give either a source (rec:FILE, file:FILE, -, a device) or --simulate");
  if (cfg.duration_s < 0.0 || !std::isfinite(cfg.duration_s)) throw UsageError("--duration: must be >= 0 seconds");
  if (cfg.flush_ms <= 0) throw UsageError("--flush-ms: must be a positive number of milliseconds");

  RecordingMetadata meta;
  meta.software = std::string("magtrack-cli ") + library_version();
  meta.note = cfg.note;
  if (!cfg.calibration_file.empty()) {
    meta.calibration_json = read_text(cfg.calibration_file, "--calibration");
    try {
      static_cast<void>(calibration_from_json(meta.calibration_json));  // stored as given, once it is valid
    } catch (const Error& e) {
      throw UsageError(fmt::format("--calibration {}: {} (docs/calibration.md)", cfg.calibration_file, e.what()));
    }
  }
  RecordingWriterOptions wopt;
  wopt.flush_interval = std::chrono::milliseconds(cfg.flush_ms);
  const auto wall_start = std::chrono::steady_clock::now();
  InterruptScope interrupt;
  auto out_of_time = [&] {
    return cfg.duration_s > 0.0 &&
           std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count() >= cfg.duration_s;
  };

  if (cfg.simulate) {
    check_positive(cfg.rate_hz, "--rate");
    if (!(cfg.noise_ut >= 0.0)) throw UsageError("--noise-uT: must be >= 0");
    if (cfg.frames == 0 && cfg.duration_s == 0.0 && !cfg.realtime)
      throw UsageError("record --simulate: give --frames N or --duration S (the simulator never ends)");
    const SensorArray geometry = load_array(cfg.array_file);
    SimulatedWire wire(geometry, cfg.scene, cfg.seed, cfg.noise_ut, cfg.rate_hz, cfg.corrupt);
    meta.device_id = cfg.device_id.empty() ? simulated_device_id(cfg.seed, cfg.noise_ut, cfg.rate_hz, geometry) : cfg.device_id;
    meta.transport = fmt::format("simulated array (scene {}, {} Hz)", cfg.scene, cfg.rate_hz);
    meta.geometry_json = geometry.to_json();
    if (meta.calibration_json.empty()) meta.calibration_json = calibration_to_json(exact_calibration(wire.array()));
    meta.start_unix_ns = unix_now_ns();
    meta.start_steady_ns = steady_now_ns();
    meta.starts_at_frame = true;  // the simulated wire starts with a whole frame
    RecordingWriter writer(cfg.output, meta, wopt);
    // Receive times: the device clock (sequence / rate) from the start, or the real arrival when paced.
    std::uint64_t frame_time = meta.start_steady_ns;
    auto add = [&](std::span<const std::uint8_t> chunk) {
      writer.add(chunk, cfg.realtime ? steady_now_ns() : frame_time);
    };
    std::uint64_t i = 0;
    for (; (cfg.frames == 0 || i < cfg.frames) && g_stop == 0 && !out_of_time() && !writer.failed(); ++i) {
      if (cfg.realtime)
        std::this_thread::sleep_until(wall_start + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                                       std::chrono::duration<double>(static_cast<double>(i) / cfg.rate_hz)));
      wire.next_frame();
      frame_time = meta.start_steady_ns + static_cast<std::uint64_t>(std::llround(static_cast<double>(i) * 1e9 / cfg.rate_hz));
      wire.take_chunks(add);
    }
    wire.take_chunks(add, /*all=*/true);
    const bool ok = writer.close();
    if (!cfg.quiet) {
      fmt::print(stderr, "magtrack-cli record --simulate: {} frames of scene {} at {} Hz, seed {}{}\n", i, cfg.scene,
                 cfg.rate_hz, cfg.seed, g_stop != 0 ? " (interrupted)" : "");
      print_writer_summary(writer, cfg.output);
    }
    if (!ok) throw RuntimeFailure(fmt::format("{}; the recording holds what was written before", writer.error()));
    return 0;
  }

  SourceOptions so;
  so.realtime = cfg.realtime;
  so.rate_hz = cfg.rate_hz;
  Source src = open_source(cfg.source, so);
  std::string origin;
  const SensorArray array = choose_array(cfg.array_file, src.recording, &origin);
  meta.geometry_json = (cfg.array_file.empty() && src.recording != nullptr) ? src.recording->geometry_json
                       : (!cfg.array_file.empty() ? array.to_json() : std::string());
  if (meta.calibration_json.empty() && src.recording != nullptr) meta.calibration_json = src.recording->calibration_json;
  meta.device_id = !cfg.device_id.empty() ? cfg.device_id : (src.recording != nullptr ? src.recording->device_id : src.device_id);
  meta.transport = src.recording != nullptr && !src.recording->transport.empty() ? src.recording->transport
                                                                               : src.transport->description();
  meta.start_unix_ns = unix_now_ns();
  meta.start_steady_ns = steady_now_ns();
  meta.starts_at_frame = src.starts_at_frame;  // every byte read is recorded, from the first on
  RecordingWriter writer(cfg.output, meta, wopt);
  // The decoder only counts frames here (the recording keeps the raw bytes), so K is the one given or
  // the one the stream shows: a device with fewer sensors than the array must not stall --frames.
  DecoderOptions dopt;
  dopt.sensors = cfg.sensors;
  dopt.aligned_start = src.starts_at_frame;
  FrameDecoder decoder(dopt);
  CountingSink counter;
  std::vector<std::uint8_t> buf(64 * 1024);
  ReadStatus last = ReadStatus::kData;
  while (g_stop == 0 && !out_of_time() && (cfg.frames == 0 || counter.frames < cfg.frames)) {
    const ReadResult r = src.transport->read(buf, std::chrono::milliseconds(100));
    if (r.bytes > 0) {
      const std::span<const std::uint8_t> chunk(buf.data(), r.bytes);
      if (!writer.add(chunk, r.receive_time_ns)) break;
      decoder.feed(chunk, counter, r.receive_time_ns);
    } else if (!writer.poll()) {
      break;
    }
    last = r.status;
    if (r.status == ReadStatus::kDisconnected) writer.add_event("disconnected", steady_now_ns());
    if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) break;
  }
  const bool ok = writer.close();
  if (!cfg.quiet) {
    const DecoderCounters& c = decoder.counters();
    fmt::print(stderr, "magtrack-cli record {}: {} frames decoded ({} rejected, {} missing){}\n", src.spec,
               c.frames_accepted, c.frames_rejected(), c.frames_missing, g_stop != 0 ? " (interrupted)" : "");
    print_writer_summary(writer, cfg.output);
    if (src.reader != nullptr) fmt::print(stderr, "  source    {}\n", src.reader->stats().describe());
  }
  if (!ok) throw RuntimeFailure(fmt::format("{}; the recording holds what was written before", writer.error()));
  if (last == ReadStatus::kDisconnected)
    throw RuntimeFailure(fmt::format("{} failed mid-stream; the recording holds everything before it",
                                     src.transport->description()));
  return 0;
}

int run_replay(const ReplayConfig& cfg) {
  ReplayOptions ro;
  ro.realtime = cfg.realtime;
  ro.speed = cfg.speed;
  if (!ro.IsValid()) throw UsageError("--speed: must be a positive number (1: as recorded)");
  std::string path = cfg.recording;
  if (path.starts_with("rec:")) path = path.substr(4);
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
    output = std::make_unique<OutputFile>(cfg.output);
    out = output->get();
  }
  std::vector<std::uint8_t> buf(kRecordingMaxChunkBytes);
  std::uint64_t first = 0, last_time = 0, chunks = 0;
  for (;;) {
    const ReadResult r = replay->read(buf, std::chrono::milliseconds(100));
    if (r.status == ReadStatus::kEnd) break;
    if (r.bytes == 0) continue;
    if (chunks == 0) first = r.receive_time_ns;
    last_time = r.receive_time_ns;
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
    fmt::print(stderr, "magtrack-cli replay {}: format {}.{}, written by {}\n", path, m.version_major, m.version_minor,
               m.software.empty() ? std::string("?") : m.software);
    fmt::print(stderr, "  device    {}\n", m.device_id.empty() ? std::string("(unknown)") : m.device_id);
    fmt::print(stderr, "  transport {}\n", m.transport.empty() ? std::string("(unknown)") : m.transport);
    fmt::print(stderr, "  geometry  {}; calibration {}\n",
               m.geometry_json.empty() ? std::string("none") : fmt::format("{} bytes of JSON", m.geometry_json.size()),
               m.calibration_json.empty() ? std::string("none") : fmt::format("{} bytes of JSON", m.calibration_json.size()));
    if (!m.note.empty()) fmt::print(stderr, "  note      {}\n", m.note);
    fmt::print(stderr, "  content   {}; {:.3f} s recorded\n", s.describe(),
               chunks > 1 ? static_cast<double>(last_time - first) * 1e-9 : 0.0);
    if (out != nullptr && cfg.output != "-") fmt::print(stderr, "  output    {} bytes -> {}\n", s.bytes, cfg.output);
  }
  return 0;
}

int run_stream(const StreamConfig& cfg) {
  SourceOptions so;
  so.realtime = cfg.realtime;
  so.rate_hz = cfg.rate_hz;
  so.speed = cfg.speed;
  Source src = open_source(cfg.source, so);
  std::string array_origin, cal_origin;
  const SensorArray array = choose_array(cfg.array_file, src.recording, &array_origin);
  const bool field = cfg.field || !cfg.calibration_file.empty();
  bool nominal = false;
  Calibration cal;
  if (field) {
    cal = choose_calibration(cfg.calibration_file, src.recording, array, &cal_origin, &nominal);
    if (nominal && !cfg.quiet) fmt::print(stderr, "magtrack-cli: warning: no calibration for {}; using a {}\n", src.spec, cal_origin);
  }
  DecoderOptions dopt;
  dopt.sensors = cfg.sensors != 0 ? cfg.sensors : array.size();
  if (dopt.sensors == array.size())
    for (const SensorPlacement& s : array.sensors) dopt.sensor_map |= SensorMap{1} << static_cast<unsigned>(s.id);
  dopt.aligned_start = src.starts_at_frame;
  FrameDecoder decoder(dopt);
  OutputFile output(cfg.output);
  const std::size_t columns = field ? array.size() : dopt.sensors;
  RowWriter writer(output.get(), cfg.format, stream_columns(columns, field));

  struct Sink final : FrameSink {
    const StreamConfig& cfg;
    RowWriter& writer;
    const Calibration* cal;
    FieldFrame frame;
    std::vector<double> values;
    std::uint64_t rows = 0, missing = 0, rejected = 0;
    bool first = true;
    std::uint64_t t0 = 0;
    Sink(const StreamConfig& c, RowWriter& w, const Calibration* k, std::size_t n) : cfg(c), writer(w), cal(k), frame(n) {
      values.reserve(3 * n + 4);
    }
    void on_frame(const RawFrame& raw) override {
      if (cfg.frames != 0 && rows >= cfg.frames) return;
      if (first) first = false, t0 = raw.receive_time_ns;
      values.clear();
      values.push_back(cfg.rate_hz > 0.0 ? static_cast<double>(raw.sequence) / cfg.rate_hz
                                         : static_cast<double>(raw.receive_time_ns - std::min(t0, raw.receive_time_ns)) * 1e-9);
      values.push_back(static_cast<double>(raw.sequence));
      if (cal != nullptr) {
        cal->apply(raw, frame);
        for (std::size_t k = 0; k < frame.size(); ++k)
          for (Eigen::Index i = 0; i < 3; ++i)
            values.push_back(frame.valid[k] != 0 ? frame.field(i, static_cast<Eigen::Index>(k)) * 1e6 : std::nan(""));
      } else {
        for (std::int16_t c : raw.raw()) values.push_back(c);
      }
      values.push_back(static_cast<double>(missing));
      values.push_back(static_cast<double>(rejected));
      missing = rejected = 0;
      writer.write(std::span<const double>(values), std::span<const std::string_view>());
      ++rows;
    }
    void on_gap(const SequenceGap& g) override { missing += g.missing; }
    void on_reject(const Rejection&) override { ++rejected; }
  } sink(cfg, writer, field ? &cal : nullptr, array.size());

  const bool flush_rows = src.live || cfg.realtime || src.spec == "-";
  std::vector<std::uint8_t> buf(flush_rows ? 4096 : 256 * 1024);
  InterruptScope interrupt;
  ReadStatus last = ReadStatus::kData;
  while (g_stop == 0 && (cfg.frames == 0 || sink.rows < cfg.frames)) {
    const ReadResult r = src.transport->read(buf, std::chrono::milliseconds(100));
    if (r.bytes > 0) decoder.feed(std::span<const std::uint8_t>(buf.data(), r.bytes), sink, r.receive_time_ns);
    if (flush_rows && r.bytes > 0) writer.flush();
    last = r.status;
    if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) break;
  }
  writer.flush();
  output.finish();
  if (!cfg.quiet) {
    const DecoderCounters& c = decoder.counters();
    fmt::print(stderr, "magtrack-cli stream {}: {} rows ({}), {} frames decoded, {} rejected, {} missing in {} gaps\n",
               src.spec, sink.rows, field ? "field, uT; calibration: " + cal_origin : std::string("raw counts"),
               c.frames_accepted, c.frames_rejected(), c.frames_missing, c.gaps);
    if (src.reader != nullptr) fmt::print(stderr, "  source    {}\n", src.reader->stats().describe());
  }
  if (last == ReadStatus::kDisconnected)
    throw RuntimeFailure(fmt::format("{} failed mid-stream", src.transport->description()));
  return 0;
}

}  // namespace magtrack::cli
