// Session's reading over real pipes and socketpairs (a caller's own transport): blocking reads and busy
// polling hand out the same rows, stop() ends a wait on a silent source, end_of_burst marks the last
// frame of what was read (where a live consumer flushes), the zero-timeout reads of busy polling are
// single non-blocking reads (no hang, end and data seen), and nothing is allocated per frame on the
// whole read -> decode -> calibrate -> fit -> row path (counted by a global operator new in this binary).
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

#include <magtrack/pose_output.hpp>
#include <magtrack/session.hpp>
#include <magtrack/sim_device.hpp>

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
    sim::SimulatedWire sim(geometry, "circle", 1, 0.15, 200.0, 0.0);
    calibration = sim::exact_calibration(sim.array());
    for (std::size_t i = 0; i < n; ++i) sim.next_frame();
    sim.take_chunks([&](std::span<const std::uint8_t> c) { bytes.insert(bytes.end(), c.begin(), c.end()); }, true);
    const double lsb = 1.0 / sim.array().lsb_per_tesla();
    tracker.fit.noise_sigma = std::sqrt(0.15e-6 * 0.15e-6 + lsb * lsb / 12.0);
    tracker.max_chi2_per_dof = 10.0;
  }
  // Session options for tracking these frames from a caller's transport (time_s from the sequence
  // number, so the rows do not depend on the host's clock).
  SessionOptions options(bool busy_poll = false) const {
    SessionOptions o;
    o.array = geometry;
    o.calibration = calibration;
    o.tracker = tracker;
    o.frame_rate_hz = 200.0;
    o.busy_poll = busy_poll;
    o.read_bytes = 4096;
    return o;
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
// read by a Session; returns the CSV text (fit_us left out: it is a time).
std::string track_through_pipe(const SimStream& setup, bool busy_poll, bool socket, std::size_t piece, microseconds gap,
                               SessionEnd* end = nullptr, SessionCounters* counters = nullptr) {
  Pipe pipe(socket);
  CountingOutput out;
  {
    PoseRowWriter rows(out.file, OutputFormat::kCsv, /*no_timing=*/true, false);
    Session session(std::make_unique<FileTransport>(pipe.r, "pipe", /*owned=*/true), setup.options(busy_poll),
                    /*starts_at_frame=*/true);
    std::thread producer([&] {
      for (std::size_t i = 0; i < setup.bytes.size(); i += piece) {
        const std::size_t n = std::min(piece, setup.bytes.size() - i);
        if (::write(pipe.w, setup.bytes.data() + i, n) != static_cast<ssize_t>(n)) break;
        std::this_thread::sleep_for(gap);
      }
      pipe.close_write();
    });
    const SessionEnd e = session.run([&](const SessionFrame& f) { rows.write(f); });
    producer.join();
    if (end != nullptr) *end = e;
    if (counters != nullptr) *counters = session.counters();
    EXPECT_EQ(session.decoder_counters().frames_rejected(), 0u);
    rows.flush();
  }
  return out.text;
}

TEST(SessionRead, BusyPollingAndBlockingReadsGiveTheSameRows) {
  const SimStream setup(120);
  for (const bool socket : {false, true}) {
    SessionEnd end_blocking = SessionEnd::kRunning, end_busy = SessionEnd::kRunning;
    SessionCounters busy_counters;
    const std::string a = track_through_pipe(setup, false, socket, 53, microseconds(300), &end_blocking);
    const std::string b = track_through_pipe(setup, true, socket, 53, microseconds(300), &end_busy, &busy_counters);
    EXPECT_EQ(end_blocking, SessionEnd::kEndOfStream);
    EXPECT_EQ(end_busy, SessionEnd::kEndOfStream);
    // Header + one row per frame (the stream starts at a frame boundary).
    EXPECT_EQ(static_cast<std::size_t>(std::count(a.begin(), a.end(), '\n')), 121u) << socket;
    EXPECT_EQ(a, b) << socket;
    // The busy poll found the pipe empty between the frames (it spun) and read every byte.
    EXPECT_GT(busy_counters.empty_reads, 0u);
    EXPECT_GT(busy_counters.reads, 0u);
  }
  // Odd pieces (a frame split across reads) give the same rows too.
  EXPECT_EQ(track_through_pipe(setup, true, false, 7, microseconds(20)),
            track_through_pipe(setup, false, false, 4096, microseconds(0)));
}

// end_of_burst marks the last frame decoded from the bytes in hand: flushing there writes each read's
// rows as soon as they exist; the last frame of the run is always such a frame.
TEST(SessionRead, EndOfBurstMarksTheLastFrameOfEachRead) {
  const SimStream setup(30);
  Pipe pipe;
  CountingOutput out;
  PoseRowWriter rows(out.file, OutputFormat::kCsv, true, false);
  SessionOptions options = setup.options();
  options.read_bytes = 256;  // several reads
  Session session(std::make_unique<FileTransport>(pipe.r, "pipe", true), options, true);
  ASSERT_EQ(::write(pipe.w, setup.bytes.data(), setup.bytes.size()), static_cast<ssize_t>(setup.bytes.size()));
  pipe.close_write();
  int bursts = 0;
  bool last_ends_burst = false;
  EXPECT_EQ(session.run([&](const SessionFrame& f) {
    rows.write(f);
    last_ends_burst = f.end_of_burst;
    if (f.end_of_burst) {
      rows.flush();
      ++bursts;
      EXPECT_EQ(out.writes, bursts) << "the rows so far are out at once";
    }
  }),
            SessionEnd::kEndOfStream);
  EXPECT_EQ(session.counters().frames, 30u);
  EXPECT_TRUE(last_ends_burst);
  EXPECT_GE(bursts, static_cast<int>(setup.bytes.size() / 256));  // a frame ends in nearly every 256-byte read
  EXPECT_LE(bursts, static_cast<int>(session.counters().reads));
  EXPECT_NE(out.text.find("\n0.145000,29,"), std::string::npos) << "the last row is out before the run ends";
}

TEST(SessionRead, StopEndsAWaitOnASilentSourceInBothModes) {
  const SimStream setup(1);
  for (const bool busy : {false, true}) {
    Pipe pipe;  // nobody writes, nobody closes
    SessionOptions options = setup.options(busy);
    options.read_wait = std::chrono::milliseconds(5);
    Session session(std::make_unique<FileTransport>(pipe.r, "pipe", true), options, true);
    std::atomic<bool> waiting{false};
    std::thread stopper([&] {
      while (!waiting.load()) std::this_thread::yield();
      session.stop();
    });
    waiting.store(true);
    EXPECT_EQ(session.next(), nullptr);  // returns only once stopped
    stopper.join();
    EXPECT_EQ(session.end(), SessionEnd::kStopped);
    EXPECT_EQ(session.counters().reads, 0u);
    EXPECT_GT(session.counters().empty_reads, 0u);
  }
}

TEST(SessionRead, InvalidOptionsAreRefused) {
  const SimStream setup(1);
  SessionOptions small = setup.options();
  small.read_bytes = 8;
  std::string why;
  EXPECT_FALSE(small.IsValid(&why));  // no source either
  small.source = "-";
  EXPECT_FALSE(small.IsValid(&why));
  EXPECT_NE(why.find("64 B"), std::string::npos) << why;
  Pipe pipe;
  EXPECT_THROW(Session(std::make_unique<FileTransport>(pipe.r, "pipe", true), [&] {
                 SessionOptions o = setup.options();
                 o.read_bytes = 8;
                 return o;
               }()),
               Error);
  SessionOptions no_wait = setup.options();
  no_wait.source = "-";
  no_wait.read_wait = microseconds(0);
  EXPECT_FALSE(no_wait.IsValid(nullptr));
  no_wait.busy_poll = true;  // a busy poll never waits
  EXPECT_TRUE(no_wait.IsValid(nullptr));
  SessionOptions both = no_wait;
  both.simulation = SimulationOptions{};
  EXPECT_FALSE(both.IsValid(&why));
  EXPECT_NE(why.find("exclude each other"), std::string::npos) << why;
}

// The whole live path - read, decode, calibrate, fit, format, flush - allocates nothing per frame once
// warm, in both modes, with the pull API.
TEST(SessionRead, NoAllocationPerFrameOnceWarm) {
  const SimStream setup(200);
  for (const bool busy : {false, true}) {
    Pipe pipe;
    CountingOutput out;
    PoseRowWriter rows(out.file, OutputFormat::kCsv, false, false);
    SessionOptions options = setup.options(busy);
    options.read_bytes = 64;  // about one frame per read: many reads, flushes and fits
    Session session(std::make_unique<FileTransport>(pipe.r, "pipe", true), options, true);
    ASSERT_EQ(::write(pipe.w, setup.bytes.data(), setup.bytes.size()), static_cast<ssize_t>(setup.bytes.size()));
    pipe.close_write();
    // Warm-up: the first frames (cold start of the tracker, the output's first writes).
    for (int i = 0; i < 20; ++i) {
      const SessionFrame* f = session.next();
      ASSERT_NE(f, nullptr);
      rows.write(*f);
      rows.flush();
    }
    long allocations = 0;
    {
      CountAllocations counter;
      while (const SessionFrame* f = session.next()) {
        rows.write(*f);
        if (f->end_of_burst) rows.flush();
      }
      allocations = counter.count();
    }
    EXPECT_EQ(session.end(), SessionEnd::kEndOfStream);
    EXPECT_EQ(session.counters().frames, 200u);
    EXPECT_GT(session.counters().reads, 100u);
    EXPECT_EQ(allocations, 0) << (busy ? "busy poll" : "blocking");
    EXPECT_EQ(session.tracker()->counters().cold_starts, 1u);  // warm throughout: the path measured is the live one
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
