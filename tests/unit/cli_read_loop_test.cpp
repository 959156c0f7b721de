// magtrack-cli's ReadLoop (tools/magtrack-cli/read_loop.hpp; its sources are compiled into this test) over
// real pipes and socketpairs with the CLI's PosePipeline: blocking reads and busy polling hand out the same
// rows, the stop condition ends a wait on a silent source, rows are flushed after each read only when
// asked, the zero-timeout reads of busy polling are single non-blocking reads (no hang, end and data
// seen), and nothing is allocated per frame (counted by a global operator new in this binary).
#include <gtest/gtest.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <new>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <magtrack/file_transport.hpp>
#include <magtrack/frame_decoder.hpp>

#include "exact_calibration.hpp"
#include "output.hpp"
#include "pipeline.hpp"
#include "read_loop.hpp"
#include "sim_wire.hpp"

#include "allocation_counter.hpp"


namespace {

using namespace magtrack;
using std::chrono::microseconds;

// The simulated paper array (K = 8) on the wire: `n` frames, and what the CLI tracks them with.
struct SimStream {
  SensorArray geometry = SensorArray::paper_3_plus_5();
  std::vector<std::uint8_t> bytes;
  Calibration calibration;
  TrackerOptions tracker;
  explicit SimStream(std::size_t n) {
    cli::SimulatedWire sim(geometry, "circle", 1, 0.15, 200.0, 0.0);
    calibration = cli::exact_calibration(sim.array());
    for (std::size_t i = 0; i < n; ++i) sim.next_frame();
    sim.take_chunks([&](std::span<const std::uint8_t> c) { bytes.insert(bytes.end(), c.begin(), c.end()); }, true);
    const double lsb = 1.0 / sim.array().lsb_per_tesla();
    tracker.fit.noise_sigma = std::sqrt(0.15e-6 * 0.15e-6 + lsb * lsb / 12.0);
    tracker.max_chi2_per_dof = 10.0;
  }
  DecoderOptions decoder() const {
    DecoderOptions d;
    d.sensors = geometry.size();
    d.aligned_start = true;
    return d;
  }
};

// An in-memory FILE that counts the writes that reach it (each a flush of the rows).
struct CountingOutput {
  std::string text;
  int writes = 0;
  std::FILE* file = nullptr;
  CountingOutput() {
    text.reserve(1 << 20);  // the test's own memory: no allocation while the loop under test writes
    file = ::fopencookie(this, "w", cookie_io_functions_t{nullptr, &CountingOutput::write, nullptr, nullptr});
    if (file != nullptr) std::setvbuf(file, nullptr, _IOFBF, 1 << 20);  // only fflush() writes through
  }
  ~CountingOutput() {
    if (file != nullptr) std::fclose(file);
  }
  static ssize_t write(void* cookie, const char* data, std::size_t size) {
    auto* self = static_cast<CountingOutput*>(cookie);
    self->text.append(data, size);
    ++self->writes;
    return static_cast<ssize_t>(size);
  }
};

struct Pipe {
  int r = -1, w = -1;
  explicit Pipe(bool socket = false) {
    int fds[2];
    const int rc = socket ? ::socketpair(AF_UNIX, SOCK_STREAM, 0, fds) : ::pipe(fds);
    if (rc != 0) throw std::runtime_error("no pipe");
    r = fds[0];
    w = fds[1];
  }
  void close_write() {
    if (w >= 0) ::close(w);
    w = -1;
  }
  ~Pipe() { close_write(); }  // r is owned by the FileTransport
};

// Tracks `setup`'s bytes sent through a pipe (or socketpair) in pieces of `piece` bytes every `gap`,
// read by a ReadLoop with `options`; returns the CSV text (fit_us left out: it is a time).
std::string track_through_pipe(const SimStream& setup, const cli::ReadLoopOptions& options, bool socket,
                               std::size_t piece, microseconds gap, ReadStatus* last = nullptr,
                               cli::ReadLoopStats* stats = nullptr) {
  Pipe pipe(socket);
  CountingOutput out;
  std::string text;
  {
    cli::RowWriter writer(out.file, cli::OutputFormat::kCsv, cli::pose_columns(/*no_timing=*/true, false));
    cli::PipelineOptions popt;
    popt.no_timing = true;
    popt.rate_hz = 200.0;  // time_s from the sequence number: the rows do not depend on the host's clock
    cli::PosePipeline pipeline(setup.geometry, setup.calibration, setup.tracker, writer, popt);
    FileTransport transport(pipe.r, "pipe", /*owned=*/true);
    FrameDecoder decoder(setup.decoder());
    cli::ReadLoop loop(transport, decoder, options);
    std::thread producer([&] {
      for (std::size_t i = 0; i < setup.bytes.size(); i += piece) {
        const std::size_t n = std::min(piece, setup.bytes.size() - i);
        if (::write(pipe.w, setup.bytes.data() + i, n) != static_cast<ssize_t>(n)) break;
        std::this_thread::sleep_for(gap);
      }
      pipe.close_write();
    });
    const ReadStatus s = loop.run(pipeline, &writer, [] { return false; });
    producer.join();
    if (last != nullptr) *last = s;
    if (stats != nullptr) *stats = loop.stats();
    EXPECT_EQ(decoder.counters().frames_rejected(), 0u);
    writer.flush();
  }
  return out.text;
}

TEST(ReadLoop, BusyPollingAndBlockingReadsGiveTheSameRows) {
  const SimStream setup(120);
  cli::ReadLoopOptions blocking;
  blocking.flush_each_read = true;
  cli::ReadLoopOptions busy = blocking;
  busy.busy_poll = true;
  for (const bool socket : {false, true}) {
    ReadStatus last_blocking = ReadStatus::kData, last_busy = ReadStatus::kData;
    cli::ReadLoopStats busy_stats;
    const std::string a = track_through_pipe(setup, blocking, socket, 53, microseconds(300), &last_blocking);
    const std::string b = track_through_pipe(setup, busy, socket, 53, microseconds(300), &last_busy, &busy_stats);
    EXPECT_EQ(last_blocking, ReadStatus::kEnd);
    EXPECT_EQ(last_busy, ReadStatus::kEnd);
    // Header + one row per frame (the stream starts at a frame boundary).
    EXPECT_EQ(static_cast<std::size_t>(std::count(a.begin(), a.end(), '\n')), 121u) << socket;
    EXPECT_EQ(a, b) << socket;
    // The busy poll found the pipe empty between the frames (it spun) and read every byte.
    EXPECT_GT(busy_stats.empty_reads, 0u);
    EXPECT_GT(busy_stats.reads, 0u);
  }
  // Odd pieces (a frame split across reads) give the same rows too.
  EXPECT_EQ(track_through_pipe(setup, busy, false, 7, microseconds(20)),
            track_through_pipe(setup, blocking, false, 4096, microseconds(0)));
}

TEST(ReadLoop, RowsAreFlushedAfterEachReadOnlyWhenAsked) {
  const SimStream setup(30);
  for (const bool flush : {true, false}) {
    Pipe pipe;
    CountingOutput out;
    cli::RowWriter writer(out.file, cli::OutputFormat::kCsv, cli::pose_columns(true, false));
    cli::PipelineOptions popt;
    popt.no_timing = true;
    popt.rate_hz = 200.0;
    cli::PosePipeline pipeline(setup.geometry, setup.calibration, setup.tracker, writer, popt);
    FileTransport transport(pipe.r, "pipe", true);
    FrameDecoder decoder(setup.decoder());
    cli::ReadLoopOptions options;
    options.flush_each_read = flush;
    cli::ReadLoop loop(transport, decoder, options);
    ASSERT_EQ(::write(pipe.w, setup.bytes.data(), setup.bytes.size()), static_cast<ssize_t>(setup.bytes.size()));
    pipe.close_write();
    EXPECT_EQ(loop.run(pipeline, &writer, [] { return false; }), ReadStatus::kEnd);
    EXPECT_EQ(pipeline.stats().rows, 30u);
    if (flush) {
      EXPECT_EQ(out.writes, static_cast<int>(loop.stats().reads));  // one write per read that brought bytes
      EXPECT_NE(out.text.find("\n0.145000,29,"), std::string::npos) << "the last row is out before the run ends";
    } else {
      EXPECT_EQ(out.writes, 0);  // everything still buffered (64 KiB blocks), written by the final flush
      writer.flush();
      EXPECT_EQ(out.writes, 1);
    }
  }
}

TEST(ReadLoop, StopEndsAWaitOnASilentSourceInBothModes) {
  const SimStream setup(1);
  for (const bool busy : {false, true}) {
    Pipe pipe;  // nobody writes, nobody closes
    CountingOutput out;
    cli::RowWriter writer(out.file, cli::OutputFormat::kCsv, cli::pose_columns(true, false));
    cli::PosePipeline pipeline(setup.geometry, setup.calibration, setup.tracker, writer, cli::PipelineOptions{});
    FileTransport transport(pipe.r, "pipe", true);
    FrameDecoder decoder(setup.decoder());
    cli::ReadLoopOptions options;
    options.busy_poll = busy;
    options.wait = std::chrono::milliseconds(5);
    cli::ReadLoop loop(transport, decoder, options);
    int checks = 0;
    EXPECT_EQ(loop.run(pipeline, &writer, [&] { return ++checks == 20; }), ReadStatus::kTimeout);
    EXPECT_EQ(checks, 20);
    EXPECT_EQ(loop.stats().reads, 0u);
    EXPECT_EQ(loop.stats().empty_reads, 20u);
  }
}

TEST(ReadLoop, InvalidOptionsAreRefused) {
  const SimStream setup(1);
  Pipe pipe;
  FileTransport transport(pipe.r, "pipe", true);
  FrameDecoder decoder(setup.decoder());
  cli::ReadLoopOptions small;
  small.buffer_bytes = 8;
  std::string why;
  EXPECT_FALSE(small.IsValid(&why));
  EXPECT_NE(why.find("64 B"), std::string::npos);
  EXPECT_THROW(cli::ReadLoop(transport, decoder, small), std::invalid_argument);
  cli::ReadLoopOptions no_wait;
  no_wait.wait = microseconds(0);
  EXPECT_FALSE(no_wait.IsValid());
  no_wait.busy_poll = true;  // a busy poll never waits
  EXPECT_TRUE(no_wait.IsValid());
}

// The CLI's whole live path - read, decode, calibrate, fit, format, flush - allocates nothing per frame
// once warm, in both modes.
TEST(ReadLoop, NoAllocationPerFrameOnceWarm) {
  const SimStream setup(200);
  for (const bool busy : {false, true}) {
    Pipe pipe;
    CountingOutput out;
    cli::RowWriter writer(out.file, cli::OutputFormat::kCsv, cli::pose_columns(false, false));
    cli::PipelineOptions popt;
    cli::PosePipeline pipeline(setup.geometry, setup.calibration, setup.tracker, writer, popt);
    FileTransport transport(pipe.r, "pipe", true);
    FrameDecoder decoder(setup.decoder());
    cli::ReadLoopOptions options;
    options.busy_poll = busy;
    options.flush_each_read = true;
    options.buffer_bytes = 64;  // about one frame per read: many reads, flushes and fits
    cli::ReadLoop loop(transport, decoder, options);
    ASSERT_EQ(::write(pipe.w, setup.bytes.data(), setup.bytes.size()), static_cast<ssize_t>(setup.bytes.size()));
    pipe.close_write();
    // Warm-up: the first frames (cold start of the tracker, the output's first writes).
    EXPECT_EQ(loop.run(pipeline, &writer, [&] { return pipeline.stats().rows >= 20; }), ReadStatus::kTimeout);
    long allocations = 0;
    ReadStatus last = ReadStatus::kData;
    {
      CountAllocations counter;
      last = loop.run(pipeline, &writer, [] { return false; });
      allocations = counter.count();
    }
    EXPECT_EQ(last, ReadStatus::kEnd);
    EXPECT_EQ(pipeline.stats().rows, 200u);
    EXPECT_GT(loop.stats().reads, 100u);
    EXPECT_EQ(allocations, 0) << (busy ? "busy poll" : "blocking");
    EXPECT_EQ(pipeline.tracker().counters().cold_starts, 1u);  // warm throughout: the path measured is the live one
  }
}

// Busy polling's zero-timeout reads: a pipe and a socketpair with nothing in them return at once (no
// wait), then the bytes, then the end; nothing is lost between.
TEST(FileTransportZeroTimeout, EmptyThenDataThenEndOnPipesAndSockets) {
  for (const bool socket : {false, true}) {
    Pipe pipe(socket);
    FileTransport t(pipe.r, socket ? "socketpair" : "pipe", true);
    std::vector<std::uint8_t> buf(16);
    for (int i = 0; i < 1000; ++i) ASSERT_EQ(t.read(buf, microseconds(0)).status, ReadStatus::kTimeout);
    const std::uint8_t msg[20] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20};
    ASSERT_EQ(::write(pipe.w, msg, sizeof msg), 20);
    const std::uint64_t before = steady_now_ns();
    ReadResult r = t.read(buf, microseconds(0));
    ASSERT_EQ(r.status, ReadStatus::kData);
    ASSERT_EQ(r.bytes, 16u);
    EXPECT_GE(r.receive_time_ns, before);
    EXPECT_EQ(buf[15], 16);
    r = t.read(buf, microseconds(0));
    ASSERT_EQ(r.bytes, 4u);
    EXPECT_EQ(buf[3], 20);
    EXPECT_EQ(t.read(buf, microseconds(0)).status, ReadStatus::kTimeout);
    pipe.close_write();
    EXPECT_EQ(t.read(buf, microseconds(0)).status, ReadStatus::kEnd);
    EXPECT_EQ(t.counters().bytes_read, 20u);
  }
}

}  // namespace
