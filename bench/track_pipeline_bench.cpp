// `magtrack-cli track rec:FILE` in-process: a Session on the recording (reader -> FrameDecoder ->
// Calibration::apply -> Tracker) -> CSV rows (PoseRowWriter), the path the CLI runs, on one core.
// Target (issue 5): >= 200,000 frames/s end to end for K = 8. Counters split the time per frame into the
// fit (Tracker::update) and everything else (reading, decoding, calibration, formatting, writing).
// The frames: the simulated paper array (seed 1, circle scene, 100 Hz), recorded in memory in the chunks
// of `record --simulate`. Run e.g.
//   build/release/bench/track_pipeline_bench --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
// bench/track_throughput.sh times the real binary on a 1,000,000-frame file.
#include <benchmark/benchmark.h>

#include <chrono>
#include <string>
#include <thread>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <vector>

#include <stdlib.h>
#include <unistd.h>

#include <string>

#include <magtrack/frame_decoder.hpp>
#include <magtrack/pose_output.hpp>
#include <magtrack/pose_publisher.hpp>
#include <magtrack/recording.hpp>
#include <magtrack/session.hpp>
#include <magtrack/sim_device.hpp>

namespace {

using namespace magtrack;

constexpr std::size_t kFrames = 100'000;
constexpr double kRate = 100.0;

// Collects the writer's bytes in memory (a sink that never fails).
class MemorySink final : public RecordingSink {
 public:
  explicit MemorySink(std::vector<std::uint8_t>* out) : out_(out) {}
  std::size_t write(std::span<const std::uint8_t> b, std::string*) noexcept override {
    out_->insert(out_->end(), b.begin(), b.end());
    return b.size();
  }
  bool sync(std::string*) noexcept override { return true; }
  std::string description() const override { return "memory"; }

 private:
  std::vector<std::uint8_t>* out_;
};

struct Fixture {
  SensorArray geometry = SensorArray::paper_3_plus_5();
  std::vector<std::uint8_t> recording;
  std::string path;  // the recording as a file (what `track rec:FILE` reads)
  Calibration calibration;
  TrackerOptions tracker;
  Fixture() {
    sim::SimulatedWire wire(geometry, "circle", 1, 0.15, kRate, 0.0);
    calibration = sim::exact_calibration(wire.array());
    {
      RecordingWriter w(std::make_unique<MemorySink>(&recording), {});
      std::uint64_t t = 1'000'000'000;
      auto add = [&](std::span<const std::uint8_t> c) { w.add(c, t); };
      for (std::size_t i = 0; i < kFrames; ++i) {
        wire.next_frame();
        t = 1'000'000'000 + static_cast<std::uint64_t>(std::llround(static_cast<double>(i) * 1e9 / kRate));
        wire.take_chunks(add);
      }
      wire.take_chunks(add, true);
    }
    const double lsb = 1.0 / wire.array().lsb_per_tesla();
    tracker.fit.noise_sigma = std::sqrt(0.15e-6 * 0.15e-6 + lsb * lsb / 12.0);
    tracker.max_chi2_per_dof = 10.0;
    char name[] = "/tmp/track_pipeline_bench_XXXXXX";
    const int fd = ::mkstemp(name);
    if (fd >= 0) {
      path = name;
      if (::write(fd, recording.data(), recording.size()) != static_cast<ssize_t>(recording.size())) path.clear();
      ::close(fd);
    }
  }
  ~Fixture() {
    if (!path.empty()) ::unlink(path.c_str());
  }
  SessionOptions session_options() const {
    SessionOptions o;
    o.source = "rec:" + path;
    o.array = geometry;
    o.calibration = calibration;
    o.tracker = tracker;
    return o;
  }
};

const Fixture& fixture() {
  static const Fixture f;
  return f;
}

void BM_TrackRecordingToCsv(benchmark::State& state) {
  const Fixture& f = fixture();
  std::FILE* devnull = std::fopen("/dev/null", "wb");
  double fit_s = 0.0, rows = 0.0, wall_s = 0.0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    Session session(f.session_options());
    PoseRowWriter rows_out(devnull, OutputFormat::kCsv, /*no_timing=*/true, false);
    session.run([&](const SessionFrame& frame) { rows_out.write(frame); });
    rows_out.flush();
    wall_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    fit_s += session.counters().fit_us.sum() * 1e-6;
    rows += static_cast<double>(session.counters().frames);
    if (session.counters().frames != kFrames - 1) state.SkipWithError("frames lost");  // unaligned start: the first is skipped
  }
  std::fclose(devnull);
  state.SetItemsProcessed(static_cast<std::int64_t>(rows));
  // Per frame, averaged over the iterations: all of it, the fit (Tracker::update), and the rest.
  state.counters["total_us"] = wall_s * 1e6 / rows;
  state.counters["fit_us"] = fit_s * 1e6 / rows;
  state.counters["rest_us"] = (wall_s - fit_s) * 1e6 / rows;
}
BENCHMARK(BM_TrackRecordingToCsv)->Unit(benchmark::kMillisecond)->UseRealTime();

// The same with the live view's publisher fed every frame (magtrack-cli track --serve): what serving
// adds to the tracking thread. Arg 0: nobody listening; 1: a reader thread taking every pose it can
// (a stream), so the publisher also wakes a sleeping reader.
void BM_TrackRecordingToCsvAndPublish(benchmark::State& state) {
  const Fixture& f = fixture();
  std::FILE* devnull = std::fopen("/dev/null", "wb");
  double rows = 0.0, wall_s = 0.0;
  std::uint64_t delivered = 0, skipped = 0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    Session session(f.session_options());
    PosePublisher publisher(session.array().size());
    std::thread reader;
    if (state.range(0) == 1)
      reader = std::thread([&] {
        PoseSubscription sub(publisher, /*extras=*/true);
        std::string line;
        while (sub.next(line, std::chrono::seconds(5)) == PoseSubscription::Next::kPose) {}
        delivered += sub.delivered();
        skipped += sub.skipped();
      });
    PoseRowWriter rows_out(devnull, OutputFormat::kCsv, /*no_timing=*/true, false);
    session.run([&](const SessionFrame& frame) {
      rows_out.write(frame);
      publisher.publish(frame, session);
    });
    rows_out.flush();
    publisher.close();
    if (reader.joinable()) reader.join();
    wall_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    rows += static_cast<double>(session.counters().frames);
  }
  std::fclose(devnull);
  state.SetItemsProcessed(static_cast<std::int64_t>(rows));
  state.counters["total_us"] = wall_s * 1e6 / rows;
  if (state.range(0) == 1) state.counters["skipped_share"] = static_cast<double>(skipped) / static_cast<double>(skipped + delivered);
}
BENCHMARK(BM_TrackRecordingToCsvAndPublish)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// The CLI's track path without the fit, measured directly in CPU time (steady on a loaded machine): the
// Session over the recording file (read, decode, queue, calibrate) and PoseRowWriter's rows (Arg 0: CSV,
// 1: JSON Lines, with fit_us as the CLI writes them) to /dev/null, each frame written with a pose the
// tracker made beforehand (the first 8 frames' poses, cycled: 7 KB each, few enough to stay in cache as the pose
// the tracker has just made is). What the fit itself costs is BM_TrackRecordingToCsv's fit_us.
const std::vector<Pose>& tracked_poses() {
  static const std::vector<Pose> poses = [] {
    std::vector<Pose> p;
    Session session(fixture().session_options());
    while (const SessionFrame* f = session.next()) {
      p.push_back(*f->pose);
      if (p.size() == 8) break;
    }
    return p;
  }();
  return poses;
}

void BM_TrackPathOutsideFit(benchmark::State& state) {
  const Fixture& f = fixture();
  const std::vector<Pose>& poses = tracked_poses();
  std::FILE* devnull = std::fopen("/dev/null", "wb");
  const auto format = state.range(0) == 0 ? OutputFormat::kCsv : OutputFormat::kJsonl;
  std::uint64_t frames = 0;
  for (auto _ : state) {
    SessionOptions o = f.session_options();
    o.track = false;  // calibrated frames; the poses come from the table
    Session session(o);
    PoseRowWriter rows_out(devnull, format, /*no_timing=*/false, false);
    std::size_t i = 0;
    session.run([&](const SessionFrame& frame) {
      SessionFrame g = frame;
      g.pose = &poses[i++ % poses.size()];
      rows_out.write(g);
    });
    rows_out.flush();
    frames += session.counters().frames;
  }
  std::fclose(devnull);
  state.SetItemsProcessed(static_cast<std::int64_t>(frames));
  state.counters["us_per_frame"] = benchmark::Counter(static_cast<double>(frames), benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}
BENCHMARK(BM_TrackPathOutsideFit)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

// The same without the fit: what the CLI adds around Tracker::update (read, decode, calibrate, format,
// write), measured directly.
void BM_PipelineWithoutFit(benchmark::State& state) {
  const Fixture& f = fixture();
  std::FILE* devnull = std::fopen("/dev/null", "wb");
  FieldFrame field(f.geometry.size());
  std::vector<double> values(24, 1.2345);
  std::uint64_t frames = 0;
  for (auto _ : state) {
    RecordingReader reader{std::span<const std::uint8_t>(f.recording)};
    DecoderOptions o;
    o.num_sensors = f.geometry.size();
    FrameDecoder decoder(o);
    RowWriter writer(devnull, OutputFormat::kCsv, pose_columns(true, false));
    struct Sink final : FrameSink {
      const Calibration* cal;
      FieldFrame* field;
      RowWriter* writer;
      std::vector<double>* values;
      std::uint64_t n = 0;
      void on_frame(const RawFrame& raw) override {
        cal->apply(raw, *field);
        (*values)[0] = field->field(0, 0) * 1e6;  // a row of realistic numbers
        (*values)[1] = static_cast<double>(raw.sequence);
        for (std::size_t i = 2; i < 21; ++i) (*values)[i] = field->field(static_cast<Eigen::Index>(i % 3), static_cast<Eigen::Index>(i % 8)) * 1e9;
        writer->write(std::span<const double>(values->data(), 21), "converged");
        ++n;
      }
      void on_gap(const SequenceGap&) override {}
    } sink;
    sink.cal = &f.calibration;
    sink.field = &field;
    sink.writer = &writer;
    sink.values = &values;
    RecordingChunk chunk;
    while (reader.next(chunk)) decoder.feed(chunk.bytes, sink, chunk.receive_time_ns);
    writer.flush();
    frames += sink.n;
  }
  std::fclose(devnull);
  state.SetItemsProcessed(static_cast<std::int64_t>(frames));
  state.counters["us_per_frame"] = benchmark::Counter(static_cast<double>(frames), benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}
BENCHMARK(BM_PipelineWithoutFit)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
