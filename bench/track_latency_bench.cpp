// Latency from the arrival of a frame's last byte to its pose being handed to the application, with a
// local transport: a producer thread writes the simulated paper array's frames (K = 8) into a pipe (or a
// socketpair) at a fixed rate, one frame per write(); the consumer is the CLI's live path: FileTransport
// read (poll + read) -> FrameDecoder -> Calibration::apply -> Tracker::update -> CSV row (PosePipeline).
// Latency = steady clock when the pose is handed out - steady clock just before the producer's write()
// (an upper bound: it includes the write call itself). Target (issue 5): p99 <= 100 us. Reported as counters
// p50_us, p99_us, max_us over `frames` frames per run (the first 10, warm-up and cold start, excluded),
// and proc_p50_us / proc_p99_us: from read() returning the bytes to the pose (this process's share; the
// rest is the kernel waking the reader, which a loaded machine delays).
//   build/release/bench/track_latency_bench --benchmark_repetitions=5
#include <benchmark/benchmark.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <thread>
#include <vector>

#include <magtrack/file_transport.hpp>
#include <magtrack/frame_decoder.hpp>

#include "exact_calibration.hpp"
#include "output.hpp"
#include "pipeline.hpp"
#include "sim_wire.hpp"

namespace {

using namespace magtrack;

struct Frames {
  SensorArray geometry = SensorArray::paper_3_plus_5();
  std::vector<std::vector<std::uint8_t>> wire;  // one frame's bytes each
  Calibration calibration;
  TrackerOptions tracker;
  explicit Frames(std::size_t n) {
    cli::SimulatedWire sim(geometry, "circle", 1, 0.15, 200.0, 0.0);
    calibration = cli::exact_calibration(sim.array());
    std::vector<std::uint8_t> all;
    for (std::size_t i = 0; i < n; ++i) {
      sim.next_frame();
      sim.take_chunks([&](std::span<const std::uint8_t> c) { all.insert(all.end(), c.begin(), c.end()); }, true);
    }
    const std::size_t size = wire::frame_size(geometry.size());
    for (std::size_t i = 0; i + size <= all.size(); i += size) wire.emplace_back(all.begin() + static_cast<std::ptrdiff_t>(i), all.begin() + static_cast<std::ptrdiff_t>(i + size));
    const double lsb = 1.0 / sim.array().lsb_per_tesla();
    tracker.fit.noise_sigma = std::sqrt(0.15e-6 * 0.15e-6 + lsb * lsb / 12.0);
    tracker.max_chi2_per_dof = 10.0;
  }
};

// Hands each frame to the pipeline, then notes when its pose is out.
struct TimedSink final : FrameSink {
  cli::PosePipeline* pipeline = nullptr;
  const std::vector<std::atomic<std::uint64_t>>* written = nullptr;
  std::vector<double> latency_us;
  std::vector<double> processing_us;  // from read() returning the bytes to the pose: this process's part
  void on_frame(const RawFrame& raw) override {
    pipeline->on_frame(raw);
    const std::uint64_t done = steady_now_ns();
    const std::uint64_t sent = (*written)[raw.sequence].load(std::memory_order_acquire);
    if (raw.sequence >= 10 && sent != 0 && done >= sent) {
      latency_us.push_back(static_cast<double>(done - sent) * 1e-3);
      processing_us.push_back(static_cast<double>(done - raw.receive_time_ns) * 1e-3);
    }
  }
  void on_gap(const SequenceGap& g) override { pipeline->on_gap(g); }
  void on_reject(const Rejection& r) override { pipeline->on_reject(r); }
};

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const auto rank = static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size())));
  return v[std::clamp<std::size_t>(rank, 1, v.size()) - 1];
}

// range(0): frame rate, Hz; range(1): 0 pipe, 1 socketpair.
void BM_LatencyLastByteToPose(benchmark::State& state) {
  const double rate = static_cast<double>(state.range(0));
  static const Frames frames(2000);
  const std::size_t n = std::min(static_cast<std::size_t>(rate), frames.wire.size());  // up to 1 s of frames
  std::vector<double> all, processing;
  for (auto _ : state) {
    int fds[2];
    const bool socket = state.range(1) != 0;
    if ((socket ? ::socketpair(AF_UNIX, SOCK_STREAM, 0, fds) : ::pipe(fds)) != 0) {
      state.SkipWithError("no pipe");
      return;
    }
    std::vector<std::atomic<std::uint64_t>> written(n);
    std::FILE* devnull = std::fopen("/dev/null", "wb");
    cli::RowWriter writer(devnull, cli::OutputFormat::kCsv, cli::pose_columns(false, false));
    cli::PipelineOptions popt;
    cli::PosePipeline pipeline(frames.geometry, frames.calibration, frames.tracker, writer, popt);
    TimedSink sink;
    sink.pipeline = &pipeline;
    sink.written = &written;
    sink.latency_us.reserve(n);
    sink.processing_us.reserve(n);
    FileTransport transport(fds[0], socket ? "socketpair" : "pipe", /*owned=*/true);
    DecoderOptions dopt;
    dopt.sensors = frames.geometry.size();
    dopt.aligned_start = true;
    FrameDecoder decoder(dopt);

    std::thread producer([&] {
      const auto start = std::chrono::steady_clock::now();
      for (std::size_t i = 0; i < n; ++i) {
        std::this_thread::sleep_until(start + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                                  std::chrono::duration<double>(static_cast<double>(i) / rate)));
        const std::vector<std::uint8_t>& f = frames.wire[i];
        // Stamped before the write (the consumer may have the pose before write() returns here): the
        // latency includes the write call, an upper bound on the time since the last byte arrived.
        written[i].store(steady_now_ns(), std::memory_order_release);
        const ssize_t w = ::write(fds[1], f.data(), f.size());
        if (w != static_cast<ssize_t>(f.size())) break;
      }
      ::close(fds[1]);
    });
    std::vector<std::uint8_t> buf(4096);
    for (;;) {
      const ReadResult r = transport.read(buf, std::chrono::milliseconds(100));
      if (r.bytes > 0) decoder.feed(std::span<const std::uint8_t>(buf.data(), r.bytes), sink, r.receive_time_ns);
      if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) break;
    }
    producer.join();
    writer.flush();
    std::fclose(devnull);
    all.insert(all.end(), sink.latency_us.begin(), sink.latency_us.end());
    processing.insert(processing.end(), sink.processing_us.begin(), sink.processing_us.end());
  }
  state.counters["frames"] = static_cast<double>(all.size());
  state.counters["p50_us"] = quantile(all, 0.5);
  state.counters["p99_us"] = quantile(all, 0.99);
  state.counters["max_us"] = all.empty() ? std::nan("") : *std::max_element(all.begin(), all.end());
  // The part after read() returned (decode, calibrate, fit, format): without the kernel's wake-up.
  state.counters["proc_p50_us"] = quantile(processing, 0.5);
  state.counters["proc_p99_us"] = quantile(processing, 0.99);
}
BENCHMARK(BM_LatencyLastByteToPose)
    ->Args({200, 0})
    ->Args({1000, 0})
    ->Args({1000, 1})
    ->Iterations(1)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace
