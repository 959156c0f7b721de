// FileTransport and open_file_transport (file_transport.hpp).
#include "magtrack/file_transport.hpp"

#include <fcntl.h>
#include <poll.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <utility>

#include "magtrack/error.hpp"
#include "transport/pacing.hpp"

namespace magtrack {

bool FileTransportOptions::IsValid(std::string* error) const {
  auto bad = [&](const char* why) {
    if (error != nullptr) *error = why;
    return false;
  };
  if (!(frame_rate_hz >= 0.0) || !std::isfinite(frame_rate_hz))
    return bad("file frame rate must be 0 (as fast as possible) or a positive number of frames per second");
  if (read_bytes < 64 || read_bytes > (std::size_t{64} << 20)) return bad("file read_bytes must be 64 B .. 64 MiB");
  return true;
}

FileTransport::FileTransport(const std::string& path, FileTransportOptions options) : options_(options) {
  if (path == "-") {
    fd_ = STDIN_FILENO;
    owned_ = false;
    description_ = "stdin";
  } else {
    fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_ < 0)
      throw Error("cannot open '" + path + "': " + std::strerror(errno) + "; check the path (file:PATH reads a raw byte file)");
    owned_ = true;
    description_ = "file:" + path;
  }
  init();
}

FileTransport::FileTransport(int fd, std::string description, bool owned, FileTransportOptions options)
    : fd_(fd), owned_(owned), description_(std::move(description)), options_(options) {
  if (fd_ < 0) throw Error(description_ + ": not an open descriptor");
  init();
}

void FileTransport::init() {
  std::string why;
  if (!options_.IsValid(&why)) {
    if (owned_) ::close(fd_);
    throw Error(why);
  }
  struct stat st {};
  if (::fstat(fd_, &st) == 0 && S_ISDIR(st.st_mode)) {
    if (owned_) ::close(fd_);
    throw Error(description_ + " is a directory, not a file");
  }
  const bool have_stat = ::fstat(fd_, &st) == 0;
  pollable_ = !(have_stat && S_ISREG(st.st_mode));
  nowait_reads_ = have_stat && (S_ISFIFO(st.st_mode) || S_ISSOCK(st.st_mode));
  if (options_.frame_rate_hz > 0.0) buf_.resize(options_.read_bytes);
}

FileTransport::~FileTransport() {
  if (owned_ && fd_ >= 0) ::close(fd_);
}

void FileTransport::write(std::span<const std::uint8_t> /*bytes*/) {
  throw Error(description_ + " is read-only; commands go to a live device");
}

ReadResult FileTransport::read_raw(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept {
  ReadResult r;
  ssize_t n = 0;
  if (pollable_ && timeout.count() <= 0 && nowait_reads_) {
    // A zero timeout (a busy-polling reader) on a pipe or socket: one non-blocking read, no poll(), and
    // the descriptor's flags stay as they are (stdin may be shared). Where the kernel refuses RWF_NOWAIT
    // (EOPNOTSUPP: an old kernel), poll() + read() as below.
    iovec v{out.data(), out.size()};
    do {
      n = ::preadv2(fd_, &v, 1, -1, RWF_NOWAIT);
    } while (n < 0 && errno == EINTR);
    if (n >= 0 || (errno != EOPNOTSUPP && errno != EINVAL)) return finish_read(n);
    nowait_reads_ = false;
  }
  if (pollable_) {
    pollfd p{fd_, POLLIN, 0};
    const auto ms = std::chrono::ceil<std::chrono::milliseconds>(timeout).count();
    int rc = 0;
    do {
      rc = ::poll(&p, 1, static_cast<int>(std::min<long long>(ms, 1'000'000'000LL)));
    } while (rc < 0 && errno == EINTR);
    if (rc == 0) return r;  // timeout
    if (rc < 0) {
      error_ = std::string("poll: ") + std::strerror(errno);
      r.status = ReadStatus::kDisconnected;
      return r;
    }
  }
  do {
    n = ::read(fd_, out.data(), out.size());
  } while (n < 0 && errno == EINTR);
  return finish_read(n);
}

ReadResult FileTransport::finish_read(long n) noexcept {
  ReadResult r;
  r.receive_time_ns = steady_now_ns();
  if (n > 0) {
    r.bytes = static_cast<std::size_t>(n);
    r.status = ReadStatus::kData;
    counters_.bytes_read += r.bytes;
  } else if (n == 0) {
    r.status = ReadStatus::kEnd;
  } else if (errno == EAGAIN || errno == EWOULDBLOCK) {
    r.status = ReadStatus::kTimeout;
  } else {
    error_ = std::strerror(errno);
    r.status = ReadStatus::kDisconnected;
  }
  return r;
}

ReadResult FileTransport::read_paced(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept {
  // Wait for this frame's slot (only before its first byte).
  if (frame_fill_ == 0) {
    const std::uint64_t now = steady_now_ns();
    if (frames_out_ == 0 && pace_start_ns_ == 0) pace_start_ns_ = now;
    const std::uint64_t due = io_detail::frame_due_ns(pace_start_ns_, frames_out_, options_.frame_rate_hz);
    if (!io_detail::sleep_until_due(now, due, timeout)) return {0, ReadStatus::kTimeout, 0};
  }
  if (begin_ == end_) {
    if (source_done_) return {0, source_status_, 0};
    begin_ = end_ = 0;
    const ReadResult r = read_raw(std::span<std::uint8_t>(buf_), timeout);
    if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) {
      source_done_ = true;
      source_status_ = r.status;
      return {0, r.status, 0};
    }
    if (r.bytes == 0) return {0, ReadStatus::kTimeout, 0};
    end_ = r.bytes;
  }
  // Up to and including the next terminator.
  const std::uint8_t* start = buf_.data() + begin_;
  const std::size_t avail = end_ - begin_;
  const void* ff = std::memchr(start, 0xFF, avail);
  const std::size_t to_end = ff != nullptr ? static_cast<std::size_t>(static_cast<const std::uint8_t*>(ff) - start) + 1 : avail;
  const std::size_t n = std::min(out.size(), to_end);
  std::memcpy(out.data(), start, n);
  begin_ += n;
  frame_fill_ += n;
  if (n == to_end && ff != nullptr) {
    frame_fill_ = 0;
    ++frames_out_;
  }
  return {n, ReadStatus::kData, steady_now_ns()};
}

ReadResult FileTransport::read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept {
  if (ended_) return {0, ReadStatus::kEnd, 0};
  if (out.empty()) return {0, ReadStatus::kTimeout, 0};
  const ReadResult r = options_.frame_rate_hz > 0.0 ? read_paced(out, timeout) : read_raw(out, timeout);
  if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) ended_ = true;
  return r;
}

bool is_file_spec(std::string_view spec) noexcept {
  return spec == "-" || spec.starts_with("file:") || spec.starts_with("rec:");
}

std::unique_ptr<Transport> open_file_transport(std::string_view spec, const FileSourceOptions& options) {
  if (spec == "-" || spec.starts_with("file:")) {
    FileTransportOptions fo;
    fo.frame_rate_hz = options.frame_rate_hz;
    const std::string path = spec == "-" ? std::string("-") : std::string(spec.substr(5));
    if (path.empty()) throw Error("file: needs a path (file:PATH)");
    return std::make_unique<FileTransport>(path, fo);
  }
  if (spec.starts_with("rec:")) {
    const std::string path(spec.substr(4));
    if (path.empty()) throw Error("rec: needs a path (rec:PATH)");
    ReplayOptions ro;
    ro.realtime = options.realtime;
    ro.speed = options.speed;
    return std::make_unique<RecordingReplay>(path, ro);
  }
  return nullptr;
}

}  // namespace magtrack
