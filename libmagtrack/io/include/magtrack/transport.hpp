// Transport: a byte stream to and from a device (or a file standing in for one), the one interface the
// rest of the host side sees. Implementations: libusb (CDC-ACM bulk endpoints), serial tty, TCP, file
// and stdin, recording replay, the simulated device (docs/devices.md lists the specs that open them).
//
// Reads hand out bytes as they arrived, with the host time the chunk arrived: the decoder stamps frames
// with it and the recorder stores it. read() never throws: the real-time path sees a status.
#pragma once

#include "magtrack/export.hpp"

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>

#include "magtrack/frame_decoder.hpp"  // steady_now_ns()

namespace magtrack {

enum class ReadStatus : std::uint8_t {
  kData,          // bytes > 0
  kTimeout,       // nothing arrived within the timeout (bytes == 0); try again
  kEnd,           // the stream ended for good (end of file or replay, peer closed); bytes may be > 0
  kDisconnected,  // the device vanished (unplugged, I/O error); reopen to continue; bytes may be > 0
};

struct MAGTRACK_EXPORT ReadResult {
  std::size_t bytes = 0;
  ReadStatus status = ReadStatus::kTimeout;
  std::uint64_t receive_time_ns = 0;  // steady-clock ns (steady_now_ns()) when the last of these bytes
                                      // arrived; for a replay, the recorded time
};

// Counters every transport keeps; nothing is lost silently.
struct MAGTRACK_EXPORT TransportCounters {
  std::uint64_t bytes_read = 0;
  std::uint64_t bytes_written = 0;
  std::uint64_t bytes_dropped = 0;   // arrived but lost before read() (e.g. the reader ring was full)
  std::uint64_t reconnects = 0;
  // A paced replay whose recorded time jumps ahead by more than its longest wait (ReplayOptions::max_wait)
  // waits only that long and goes on: how often it did, and the recorded time it skipped, s.
  std::uint64_t waits_capped = 0;
  double skipped_s = 0.0;
};

class MAGTRACK_EXPORT Transport {
 public:
  virtual ~Transport() = default;
  // Up to out.size() bytes as soon as any are available, waiting at most `timeout` (0: poll).
  virtual ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept = 0;
  // Writes all of `bytes` (commands). Throws magtrack::Error when the transport cannot (read-only,
  // disconnected).
  virtual void write(std::span<const std::uint8_t> bytes) = 0;
  // What this is, for messages: "usb 1209:4d54 serial 3a0041..." , "file frames.bin".
  virtual std::string description() const = 0;
  virtual TransportCounters counters() const = 0;
  // False for files and replays (no commands can be sent).
  virtual bool writable() const = 0;
};

}  // namespace magtrack
