// The reading side of `track SOURCE`: Transport -> FrameDecoder -> a FrameSink (the PosePipeline), rows
// handed out after each read that brought bytes when the output is live. track_latency_bench runs this
// same loop, so the latency it reports is the CLI's.
//
// Two ways to wait for the next bytes:
//   blocking (default)  read() sleeps in the kernel up to `wait`; the stop condition is checked between
//                       reads. Costs nothing while idle; each frame pays the kernel's wake-up of this
//                       thread and the caches it finds cold (docs/cli.md, Speed: tens of us at p99).
//   busy poll           read() with a zero timeout in a spin (one non-blocking system call per attempt,
//                       none for USB): no sleep, no wake-up, the caches stay warm. Burns a whole core
//                       while running; helps only when a core is free for it (on a loaded machine the
//                       spinning thread is preempted and the tail gets worse).
// Nothing is allocated per read or per frame (the buffer is allocated once).
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include <magtrack/frame_decoder.hpp>
#include <magtrack/transport.hpp>

#include "output.hpp"

namespace magtrack::cli {

struct ReadLoopOptions {
  bool busy_poll = false;        // spin on zero-timeout reads instead of sleeping in the kernel
  bool flush_each_read = false;  // write the rows out after every read that brought bytes (live output)
  std::size_t buffer_bytes = 4096;  // bytes asked per read (>= 64)
  std::chrono::microseconds wait{std::chrono::milliseconds(100)};  // blocking: longest sleep per read (> 0)
  bool IsValid(std::string* why = nullptr) const;
};

struct ReadLoopStats {
  std::uint64_t reads = 0;        // reads that brought bytes
  std::uint64_t empty_reads = 0;  // reads that brought nothing (timeouts; busy poll: the spins)
};

class ReadLoop {
 public:
  // Throws std::invalid_argument for invalid options.
  ReadLoop(Transport& transport, FrameDecoder& decoder, const ReadLoopOptions& options);

  // Reads and decodes into `sink` until the stream ends (kEnd) or fails (kDisconnected), or stop() is
  // true (checked after every read; returns kTimeout then). `writer` (may be null) is flushed after each
  // read that brought bytes when flush_each_read.
  template <class Stop>
  ReadStatus run(FrameSink& sink, RowWriter* writer, Stop&& stop) {
    const std::chrono::microseconds timeout = options_.busy_poll ? std::chrono::microseconds(0) : options_.wait;
    for (;;) {
      const ReadResult r = transport_.read(buffer_, timeout);
      if (r.bytes > 0) {
        ++stats_.reads;
        decoder_.feed(std::span<const std::uint8_t>(buffer_.data(), r.bytes), sink, r.receive_time_ns);
        if (options_.flush_each_read && writer != nullptr) writer->flush();
      } else {
        ++stats_.empty_reads;
      }
      if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) return r.status;
      if (stop()) return ReadStatus::kTimeout;
      if (options_.busy_poll && r.bytes == 0) spin_pause();
    }
  }

  const ReadLoopStats& stats() const noexcept { return stats_; }
  const ReadLoopOptions& options() const noexcept { return options_; }

 private:
  // A hint to the CPU that this is a spin loop (x86 pause, ARM yield): saves power and the sibling
  // hyper-thread's share without adding a system call.
  static void spin_pause() noexcept;

  Transport& transport_;
  FrameDecoder& decoder_;
  ReadLoopOptions options_;
  std::vector<std::uint8_t> buffer_;
  ReadLoopStats stats_;
};

}  // namespace magtrack::cli
