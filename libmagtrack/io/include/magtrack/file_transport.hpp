// FileTransport: a raw byte stream from a file, stdin, a pipe or any other readable descriptor, as a
// Transport; and open_file_transport(), which opens the file-based specs:
//     file:PATH    the bytes of PATH (a capture of the device's output, frames only)
//     -            standard input (e.g. `cat capture.bin | magtrack-cli track -`)
//     rec:PATH     a recording (recording.hpp, docs/recording.md), replayed with its recorded times
// (docs/devices.md lists every spec, including the live devices).
//
// Files carry no timestamps: read() stamps each chunk with the steady clock when it was read. Paced
// (FileTransportOptions::frame_rate_hz > 0) it hands out one frame per period: the bytes up to and
// including the next 0xFF terminator (docs/protocol.md), so a capture plays at the device's rate.
// Pipes and terminals honour the read timeout (poll); a regular file never waits. A zero timeout on a pipe
// or socket is one non-blocking read (preadv2 RWF_NOWAIT, no poll), so a busy-polling reader costs one
// system call per attempt. End of file is kEnd; a read error is kDisconnected (error() says which).
// Read-only: write() throws.
#pragma once

#include "magtrack/export.hpp"

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/recording.hpp"
#include "magtrack/transport.hpp"

namespace magtrack {

struct MAGTRACK_EXPORT FileTransportOptions {
  double frame_rate_hz = 0.0;   // 0: as fast as the reader asks; > 0: one frame per 1 / rate seconds
  std::size_t read_bytes = 64 * 1024;  // bytes asked of the file per read (>= 64; paced mode's buffer)
  bool IsValid(std::string* error = nullptr) const;
};

class MAGTRACK_EXPORT FileTransport final : public Transport {
 public:
  // "-" is standard input. Throws magtrack::Error when the file cannot be opened (saying why).
  explicit FileTransport(const std::string& path, FileTransportOptions options = {});
  // An open descriptor (a pipe, a socket); closed by the destructor when `owned`.
  FileTransport(int fd, std::string description, bool owned, FileTransportOptions options = {});
  ~FileTransport() override;
  FileTransport(const FileTransport&) = delete;
  FileTransport& operator=(const FileTransport&) = delete;

  ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept override;
  void write(std::span<const std::uint8_t> bytes) override;
  std::string description() const override { return description_; }
  TransportCounters counters() const override { return counters_; }
  bool writable() const override { return false; }

  const std::string& error() const noexcept { return error_; }  // the read error behind kDisconnected

 private:
  void init();
  // Reads into out, waiting up to `timeout` on a pipe; sets status.
  ReadResult read_raw(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept;
  ReadResult read_paced(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept;
  // The result of read() returning n (stamped now; counted; EAGAIN is a timeout).
  ReadResult finish_read(long n) noexcept;

  int fd_ = -1;
  bool owned_ = false;
  bool pollable_ = false;  // not a regular file: wait with poll()
  bool nowait_reads_ = false;  // a pipe or socket: zero-timeout reads are preadv2(RWF_NOWAIT)
  std::string description_;
  FileTransportOptions options_;
  TransportCounters counters_{};
  std::string error_;
  bool ended_ = false;
  // Paced mode.
  std::vector<std::uint8_t> buf_;
  std::size_t begin_ = 0, end_ = 0;
  bool source_done_ = false;         // the descriptor reported end or an error
  ReadStatus source_status_ = ReadStatus::kEnd;
  std::uint64_t frames_out_ = 0;     // frames handed out
  std::uint64_t pace_start_ns_ = 0;
  std::size_t frame_fill_ = 0;       // bytes of the current frame handed out so far
};

// Pacing and replay choices for open_file_transport().
struct MAGTRACK_EXPORT FileSourceOptions {
  double frame_rate_hz = 0.0;  // file: and -: 0 fast, > 0 paced at that frame rate
  bool realtime = false;       // rec: pace by the recorded timestamps
  double speed = 1.0;          // rec: with realtime, that many times faster than recorded
};

// Opens "file:PATH", "-" or "rec:PATH". Returns nullptr when `spec` is none of these (another transport's
// spec); throws magtrack::Error when it is one of them and cannot be opened (the message says why).
MAGTRACK_EXPORT std::unique_ptr<Transport> open_file_transport(std::string_view spec, const FileSourceOptions& options = {});

// True for the specs open_file_transport() opens.
MAGTRACK_EXPORT bool is_file_spec(std::string_view spec) noexcept;

}  // namespace magtrack
