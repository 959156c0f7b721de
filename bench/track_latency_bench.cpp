// Latency from the arrival of a frame's last byte to its pose being handed to the application, with a
// local transport: a producer thread writes the simulated paper array's frames (K = 8) into a pipe (or a
// socketpair) at a fixed rate, one frame per write(); the consumer is the CLI's live path, the same
// objects `magtrack-cli track -` runs: a Session (FileTransport read, blocking or busy-polling ->
// FrameDecoder -> Calibration::apply -> Tracker::update) -> CSV row (PoseRowWriter), the rows flushed at
// the end of every read's frames as for a live source, through a FILE whose writes are real write()
// calls to /dev/null.
// Latency = steady clock when the pose is handed out - steady clock just before the producer's write()
// (an upper bound: it includes the write call itself). Target (issue 5): p99 <= 100 us. Counters, over
// `frames` frames per run (the first 10 of each run, warm-up and cold start, excluded):
//   p50_us, p99_us, max_us   to the pose (Tracker::update returned, the row formatted): a program using
//                            libmagtrack has it here
//   row_p50_us, row_p99_us   to the CSV row written to the output descriptor (what `track` hands on)
//   proc_p50_us, proc_p99_us from read() returning the bytes to the pose (this process's share; the rest
//                            is the kernel waking the reader, which a loaded machine delays)
//   fit_p50_us, fit_p99_us   Tracker::update alone (warm caches: ~2 us; after a sleep: several times that)
//   minflt_per_frame         page faults while reading (0: the memory stays mapped and warm)
// Arguments: frame rate (Hz), 0 pipe / 1 socketpair, 0 blocking reads / 1 busy poll (`track --busy-poll`:
// spins on non-blocking reads, burning a core; it needs a free core, else it is preempted).
//   build/release/bench/track_latency_bench --benchmark_repetitions=5
// Measured 2026-12-13 10:32 UTC, 2-core VM shared with two builds (load average 3.1), medians of 5
// repetitions in one run (us; docs/cli.md, Speed, has the whole table and what it means):
//   200 Sa/s pipe blocking     p50 44  p99 155   max 233   proc p50 25  p99 64   fit p50 14  p99 32
//   1000 Sa/s pipe blocking    p50 60  p99 882   max 1092  proc p50 18  p99 36   fit p50 9.8 p99 18
//   1000 Sa/s socket blocking  p50 45  p99 1015  max 1832  proc p50 17  p99 43   fit p50 9.2 p99 23
//   1000 Sa/s pipe busy poll   p50 15  p99 3965  max 5037  proc p50 4.4 p99 31   fit p50 2.2 p99 12
//   1000 Sa/s socket busy poll p50 14  p99 3992  max 5349  proc p50 4.4 p99 34   fit p50 2.1 p99 13
// rows out (row_p50_us) about 1-3 us after the pose; minflt_per_frame 0. The p99 is other processes
// taking the core (the busy poll's spinning thread is preempted for milliseconds), not the path.
#include <benchmark/benchmark.h>
#include <fcntl.h>
#include <sys/resource.h>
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

#include <magtrack/pose_output.hpp>
#include <magtrack/session.hpp>
#include <magtrack/sim_device.hpp>

namespace {

using namespace magtrack;

struct Frames {
  SensorArray geometry = SensorArray::paper_3_plus_5();
  std::vector<std::vector<std::uint8_t>> wire;  // one frame's bytes each
  Calibration calibration;
  TrackerOptions tracker;
  explicit Frames(std::size_t n) {
    sim::SimulatedWire sim(geometry, "circle", 1, 0.15, 200.0, 0.0);
    calibration = sim::exact_calibration(sim.array());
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

using SentTimes = std::vector<std::atomic<std::uint64_t>>;

// Notes when each frame's pose is out.
struct PoseTimes {
  const SentTimes* written = nullptr;
  std::vector<double> latency_us;
  std::vector<double> processing_us;  // from read() returning the bytes to the pose: this process's part
  std::vector<double> fit_us;
  void on_pose(const SessionFrame& f) {
    const std::uint64_t done = steady_now_ns();
    const RawFrame& raw = *f.raw;
    const std::uint64_t sent = raw.sequence < written->size() ? (*written)[raw.sequence].load(std::memory_order_acquire) : 0;
    if (raw.sequence >= 10 && sent != 0 && done >= sent) {
      latency_us.push_back(static_cast<double>(done - sent) * 1e-3);
      processing_us.push_back(static_cast<double>(done - raw.receive_time_ns) * 1e-3);
      fit_us.push_back(f.fit_us);
    }
  }
};

// The CLI's output as a FILE (fopencookie): each write is a real write() to /dev/null, after which the
// time is noted for every row in it (its `seq`, the second CSV field, names the frame).
struct RowClock {
  int fd = -1;
  const SentTimes* written = nullptr;
  std::vector<double> latency_us;
  // Parser state across writes (a row may be split between two).
  std::size_t field = 0;
  std::uint64_t seq = 0;
  bool digits = false;

  static ssize_t write(void* cookie, const char* data, std::size_t size) {
    auto* self = static_cast<RowClock*>(cookie);
    const ssize_t w = ::write(self->fd, data, size);
    const std::uint64_t now = steady_now_ns();
    for (std::size_t i = 0; i < size; ++i) {
      const char c = data[i];
      if (c == '\n') {
        if (self->digits && self->seq >= 10 && self->seq < self->written->size()) {
          const std::uint64_t sent = (*self->written)[self->seq].load(std::memory_order_acquire);
          if (sent != 0 && now >= sent) self->latency_us.push_back(static_cast<double>(now - sent) * 1e-3);
        }
        self->field = 0;
        self->seq = 0;
        self->digits = false;
      } else if (c == ',') {
        ++self->field;
      } else if (self->field == 1 && c >= '0' && c <= '9') {
        self->seq = self->seq * 10 + static_cast<std::uint64_t>(c - '0');
        self->digits = true;
      }
    }
    return w;
  }
};

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const auto rank = static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size())));
  return v[std::clamp<std::size_t>(rank, 1, v.size()) - 1];
}

long minor_faults() {
  rusage u{};
  ::getrusage(RUSAGE_THREAD, &u);
  return u.ru_minflt;
}

// range(0): frame rate, Hz; range(1): 0 pipe, 1 socketpair; range(2): 0 blocking reads, 1 busy poll.
void BM_LatencyLastByteToPose(benchmark::State& state) {
  const double rate = static_cast<double>(state.range(0));
  static const Frames frames(2000);
  const std::size_t n = std::min(static_cast<std::size_t>(rate), frames.wire.size());  // up to 1 s of frames
  std::vector<double> all, rows, processing, fits;
  long faults = 0;
  for (auto _ : state) {
    int fds[2];
    const bool socket = state.range(1) != 0;
    if ((socket ? ::socketpair(AF_UNIX, SOCK_STREAM, 0, fds) : ::pipe(fds)) != 0) {
      state.SkipWithError("no pipe");
      return;
    }
    SentTimes written(n);
    RowClock row_clock;
    row_clock.fd = ::open("/dev/null", O_WRONLY | O_CLOEXEC);
    row_clock.written = &written;
    row_clock.latency_us.reserve(n);
    std::FILE* out = ::fopencookie(&row_clock, "w", cookie_io_functions_t{nullptr, &RowClock::write, nullptr, nullptr});
    if (out == nullptr || row_clock.fd < 0) {
      state.SkipWithError("no output");
      return;
    }
    {
      PoseRowWriter rows_out(out, OutputFormat::kCsv, false, false);
      PoseTimes times;
      times.written = &written;
      times.latency_us.reserve(n);
      times.processing_us.reserve(n);
      times.fit_us.reserve(n);
      SessionOptions options;  // as `track -` from a pipe: 4 KiB reads, rows flushed after each read's frames
      options.array = frames.geometry;
      options.calibration = frames.calibration;
      options.tracker = frames.tracker;
      options.busy_poll = state.range(2) != 0;
      options.read_bytes = 4096;
      Session session(std::make_unique<FileTransport>(fds[0], socket ? "socketpair" : "pipe", /*owned=*/true), options,
                      /*starts_at_frame=*/true);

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
      const long faults_before = minor_faults();
      session.run([&](const SessionFrame& f) {
        rows_out.write(f);
        times.on_pose(f);
        if (f.end_of_burst) rows_out.flush();
      });
      faults += minor_faults() - faults_before;
      producer.join();
      rows_out.flush();
      all.insert(all.end(), times.latency_us.begin(), times.latency_us.end());
      processing.insert(processing.end(), times.processing_us.begin(), times.processing_us.end());
      fits.insert(fits.end(), times.fit_us.begin(), times.fit_us.end());
    }
    std::fclose(out);
    ::close(row_clock.fd);
    rows.insert(rows.end(), row_clock.latency_us.begin(), row_clock.latency_us.end());
  }
  state.counters["frames"] = static_cast<double>(all.size());
  state.counters["p50_us"] = quantile(all, 0.5);
  state.counters["p99_us"] = quantile(all, 0.99);
  state.counters["max_us"] = all.empty() ? std::nan("") : *std::max_element(all.begin(), all.end());
  state.counters["row_p50_us"] = quantile(rows, 0.5);
  state.counters["row_p99_us"] = quantile(rows, 0.99);
  // The part after read() returned (decode, calibrate, fit, format): without the kernel's wake-up.
  state.counters["proc_p50_us"] = quantile(processing, 0.5);
  state.counters["proc_p99_us"] = quantile(processing, 0.99);
  state.counters["fit_p50_us"] = quantile(fits, 0.5);
  state.counters["fit_p99_us"] = quantile(fits, 0.99);
  state.counters["minflt_per_frame"] = all.empty() ? std::nan("") : static_cast<double>(faults) / static_cast<double>(all.size());
}
BENCHMARK(BM_LatencyLastByteToPose)
    ->ArgNames({"rate", "socket", "busy"})
    ->Args({200, 0, 0})
    ->Args({1000, 0, 0})
    ->Args({1000, 1, 0})
    ->Args({200, 0, 1})
    ->Args({1000, 0, 1})
    ->Args({1000, 1, 1})
    ->Iterations(1)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace
