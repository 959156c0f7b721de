// `magtrack-cli track rec:FILE` in-process: recording reader -> FrameDecoder -> Calibration::apply ->
// Tracker -> CSV rows (the CLI's own PosePipeline and RowWriter, tools/magtrack-cli), on one core.
// Target (issue 5): >= 200,000 frames/s end to end for K = 8. Counters split the time per frame into the
// fit (Tracker::update) and everything else (reading, decoding, calibration, formatting, writing).
// The frames: the simulated paper array (seed 1, circle scene, 100 Hz), recorded in memory in the chunks
// of `record --simulate`. Run e.g.
//   build/release/bench/track_pipeline_bench --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
// bench/track_throughput.sh times the real binary on a 1,000,000-frame file.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <vector>

#include <magtrack/frame_decoder.hpp>
#include <magtrack/recording.hpp>

#include "exact_calibration.hpp"
#include "output.hpp"
#include "pipeline.hpp"
#include "sim_wire.hpp"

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
  Calibration calibration;
  TrackerOptions tracker;
  Fixture() {
    cli::SimulatedWire wire(geometry, "circle", 1, 0.15, kRate, 0.0);
    calibration = cli::exact_calibration(wire.array());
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
    RecordingReader reader{std::span<const std::uint8_t>(f.recording)};
    FrameDecoder decoder([&] {
      DecoderOptions o;
      o.sensors = f.geometry.size();
      return o;
    }());
    cli::RowWriter writer(devnull, cli::OutputFormat::kCsv, cli::pose_columns(/*no_timing=*/true, false));
    cli::PipelineOptions popt;
    popt.no_timing = true;
    cli::PosePipeline pipeline(f.geometry, f.calibration, f.tracker, writer, popt);
    RecordingChunk chunk;
    while (reader.next(chunk)) decoder.feed(chunk.bytes, pipeline, chunk.receive_time_ns);
    writer.flush();
    wall_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    fit_s += pipeline.stats().fit_us.sum() * 1e-6;
    rows += static_cast<double>(pipeline.stats().rows);
    if (pipeline.stats().rows != kFrames - 1) state.SkipWithError("frames lost");
  }
  std::fclose(devnull);
  state.SetItemsProcessed(static_cast<std::int64_t>(rows));
  // Per frame, averaged over the iterations: all of it, the fit (Tracker::update), and the rest.
  state.counters["total_us"] = wall_s * 1e6 / rows;
  state.counters["fit_us"] = fit_s * 1e6 / rows;
  state.counters["rest_us"] = (wall_s - fit_s) * 1e6 / rows;
}
BENCHMARK(BM_TrackRecordingToCsv)->Unit(benchmark::kMillisecond)->UseRealTime();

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
    o.sensors = f.geometry.size();
    FrameDecoder decoder(o);
    cli::RowWriter writer(devnull, cli::OutputFormat::kCsv, cli::pose_columns(true, false));
    struct Sink final : FrameSink {
      const Calibration* cal;
      FieldFrame* field;
      cli::RowWriter* writer;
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
