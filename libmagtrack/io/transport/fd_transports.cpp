// Transports over file descriptors: serial tty (termios), TCP client, spawned process (pipes).
// One poll()-based reader/writer; the three differ only in how they open and what end-of-stream means
// (a tty that reads EOF or EIO was unplugged; a pipe or socket that reads EOF ended). The descriptors are
// non-blocking: a zero-timeout read of a socket or pipe skips the poll().
#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <termios.h>
#include <unistd.h>

#include <fmt/core.h>

#include <algorithm>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <thread>

#include "magtrack/error.hpp"
#include "magtrack/transports.hpp"

extern char** environ;

namespace magtrack {
namespace {

std::string errno_text(int e) { return std::strerror(e); }

int to_poll_ms(std::chrono::microseconds t) {
  if (t.count() <= 0) return 0;
  const auto ms = std::chrono::ceil<std::chrono::milliseconds>(t).count();
  return static_cast<int>(std::min<long long>(ms, 1 << 30));
}

void set_nonblocking(int fd) { ::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) | O_NONBLOCK); }

// write() that turns a closed pipe into EPIPE without killing the process with SIGPIPE.
ssize_t write_no_sigpipe(int fd, const void* data, std::size_t n) {
  sigset_t pipe_set, old;
  sigemptyset(&pipe_set);
  sigaddset(&pipe_set, SIGPIPE);
  sigset_t pending;
  sigemptyset(&pending);
  ::pthread_sigmask(SIG_BLOCK, &pipe_set, &old);
  sigpending(&pending);
  const bool was_pending = sigismember(&pending, SIGPIPE) == 1;
  const ssize_t r = ::write(fd, data, n);
  const int err = errno;
  if (r < 0 && err == EPIPE && !was_pending) {
    const timespec zero{0, 0};
    (void)sigtimedwait(&pipe_set, nullptr, &zero);  // consume the SIGPIPE this write raised
  }
  ::pthread_sigmask(SIG_SETMASK, &old, nullptr);
  errno = err;
  return r;
}

class FdTransport : public Transport {
 public:
  enum class Kind : std::uint8_t { kTty, kSocket, kPipe };

  FdTransport(Kind kind, int read_fd, int write_fd, std::string description, std::chrono::milliseconds write_timeout)
      : kind_(kind), read_fd_(read_fd), write_fd_(write_fd), description_(std::move(description)),
        write_timeout_(write_timeout) {}
  ~FdTransport() override { close_fds(); }
  FdTransport(const FdTransport&) = delete;
  FdTransport& operator=(const FdTransport&) = delete;

  ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept override {
    if (ended_) return ReadResult{0, end_status_, 0};
    if (out.empty()) return ReadResult{};
    // A zero timeout (a busy-polling reader) on a socket or pipe, both opened non-blocking: the read alone,
    // one system call. A tty needs the poll first: with VMIN = VTIME = 0 its read() returns 0 both when
    // nothing arrived and after a hang-up; poll() tells them apart.
    if (timeout.count() > 0 || kind_ == Kind::kTty) {
      pollfd p{read_fd_, POLLIN, 0};
      const int r = ::poll(&p, 1, to_poll_ms(timeout));
      if (r == 0 || (r < 0 && errno == EINTR)) return ReadResult{};
      if (r < 0) return end(ReadStatus::kDisconnected);
    }
    const ssize_t n = ::read(read_fd_, out.data(), out.size());
    if (n > 0) {
      counters_.bytes_read += static_cast<std::uint64_t>(n);
      return ReadResult{static_cast<std::size_t>(n), ReadStatus::kData, steady_now_ns()};
    }
    if (n < 0 && (errno == EAGAIN || errno == EINTR)) return ReadResult{};
    // EOF: a tty only reads it when the device went away (hang-up); a pipe or socket ended.
    if (n == 0 && kind_ != Kind::kTty) return end(ReadStatus::kEnd);
    return end(ReadStatus::kDisconnected);
  }

  void write(std::span<const std::uint8_t> bytes) override {
    if (ended_ && end_status_ == ReadStatus::kDisconnected) throw Error(description_ + ": disconnected");
    const auto deadline = std::chrono::steady_clock::now() + write_timeout_;
    while (!bytes.empty()) {
      ssize_t n = 0;
      if (kind_ == Kind::kSocket) n = ::send(write_fd_, bytes.data(), bytes.size(), MSG_NOSIGNAL);
      else n = write_no_sigpipe(write_fd_, bytes.data(), bytes.size());
      if (n > 0) {
        counters_.bytes_written += static_cast<std::uint64_t>(n);
        bytes = bytes.subspan(static_cast<std::size_t>(n));
        continue;
      }
      if (n < 0 && errno != EAGAIN && errno != EINTR) {
        const int e = errno;
        if (e == EPIPE || e == ECONNRESET) throw Error(description_ + ": the other end closed the stream");
        throw Error(description_ + ": write failed: " + errno_text(e));
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0)
        throw Error(fmt::format("{}: write did not finish within {} ms (the device is not reading)", description_,
                                write_timeout_.count()));
      pollfd p{write_fd_, POLLOUT, 0};
      (void)::poll(&p, 1, static_cast<int>(left.count()));
    }
  }

  std::string description() const override { return description_; }
  TransportCounters counters() const override { return counters_; }
  bool writable() const override { return true; }

 protected:
  void close_fds() {
    if (read_fd_ >= 0) ::close(read_fd_);
    if (write_fd_ >= 0 && write_fd_ != read_fd_) ::close(write_fd_);
    read_fd_ = write_fd_ = -1;
  }
  // Reads and drops whatever arrives for up to `wait`.
  void discard_input(std::chrono::milliseconds wait) {
    if (read_fd_ < 0) {
      std::this_thread::sleep_for(wait);
      return;
    }
    pollfd p{read_fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(wait.count())) <= 0) return;
    std::uint8_t sink[4096];
    if (::read(read_fd_, sink, sizeof sink) <= 0) std::this_thread::sleep_for(wait);  // EOF: just wait
  }
  void close_write_end() {
    if (write_fd_ >= 0 && write_fd_ != read_fd_) ::close(write_fd_);
    write_fd_ = -1;
  }

 private:
  ReadResult end(ReadStatus s) noexcept {
    ended_ = true;
    end_status_ = s;
    return ReadResult{0, s, 0};
  }

  Kind kind_;
  int read_fd_;
  int write_fd_;
  std::string description_;
  std::chrono::milliseconds write_timeout_;
  TransportCounters counters_;
  bool ended_ = false;
  ReadStatus end_status_ = ReadStatus::kEnd;
};

speed_t baud_constant(unsigned baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 921600: return B921600;
    case 1000000: return B1000000;
    case 2000000: return B2000000;
    default: throw Error(fmt::format("tty: unsupported baud rate {} (use 9600 .. 2000000, standard values)", baud));
  }
}

class ProcessTransport final : public FdTransport {
 public:
  ProcessTransport(pid_t pid, int read_fd, int write_fd, std::string description, std::chrono::milliseconds wt)
      : FdTransport(Kind::kPipe, read_fd, write_fd, std::move(description), wt), pid_(pid) {}
  ~ProcessTransport() override {
    // Closing its stdin asks the program to finish (magtrack-fw-sim exits); then it gets a second
    // before SIGTERM, and another before SIGKILL, so closing never hangs.
    // The program runs in its own process group, so the signals also reach what it started (a shell's
    // children). Its output is read and discarded meanwhile, so it cannot block on a full pipe.
    close_write_end();
    if (wait_for(std::chrono::milliseconds(1000))) return;
    ::kill(-pid_, SIGTERM);
    if (wait_for(std::chrono::milliseconds(1000))) return;
    ::kill(-pid_, SIGKILL);
    int status = 0;
    (void)::waitpid(pid_, &status, 0);
  }
  ProcessTransport(const ProcessTransport&) = delete;
  ProcessTransport& operator=(const ProcessTransport&) = delete;

 private:
  bool wait_for(std::chrono::milliseconds limit) {
    const auto deadline = std::chrono::steady_clock::now() + limit;
    for (;;) {
      int status = 0;
      const pid_t r = ::waitpid(pid_, &status, WNOHANG);
      if (r == pid_ || (r < 0 && errno == ECHILD)) return true;
      if (std::chrono::steady_clock::now() >= deadline) return false;
      discard_input(std::chrono::milliseconds(5));
    }
  }
  pid_t pid_;
};

bool executable(const std::filesystem::path& p) {
  std::error_code ec;
  return std::filesystem::is_regular_file(p, ec) && ::access(p.c_str(), X_OK) == 0;
}

}  // namespace

std::unique_ptr<Transport> open_tty(const std::string& path, unsigned baud, std::chrono::milliseconds write_timeout) {
  const speed_t speed = baud_constant(baud);
  const int fd = ::open(path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    const int e = errno;
    if (e == EACCES)
      throw Error(fmt::format("tty {}: permission denied: add yourself to the 'dialout' or 'plugdev' group, or "
                              "install packaging/udev/70-magtrack.rules", path));
    if (e == ENOENT) throw Error(fmt::format("tty {}: no such device: is it plugged in? (magtrack-cli list)", path));
    throw Error(fmt::format("tty {}: cannot open: {}", path, errno_text(e)));
  }
  termios t{};
  if (::tcgetattr(fd, &t) != 0) {
    const int e = errno;
    ::close(fd);
    throw Error(fmt::format("tty {}: not a terminal ({})", path, errno_text(e)));
  }
  ::cfmakeraw(&t);
  t.c_cflag |= CLOCAL | CREAD;
  t.c_cflag &= ~static_cast<tcflag_t>(CRTSCTS);
  t.c_cc[VMIN] = 0;
  t.c_cc[VTIME] = 0;
  ::cfsetispeed(&t, speed);
  ::cfsetospeed(&t, speed);
  if (::tcsetattr(fd, TCSANOW, &t) != 0) {
    const int e = errno;
    ::close(fd);
    throw Error(fmt::format("tty {}: cannot set raw mode: {}", path, errno_text(e)));
  }
  (void)::ioctl(fd, TIOCEXCL);  // one user at a time (best effort)
  // The firmware sends only while DTR is set. A pseudo-terminal has no modem lines (the ioctl fails
  // there, harmlessly).
  int lines = TIOCM_DTR | TIOCM_RTS;
  (void)::ioctl(fd, TIOCMBIS, &lines);
  ::tcflush(fd, TCIFLUSH);  // nothing stale from before we opened
  return std::make_unique<FdTransport>(FdTransport::Kind::kTty, fd, fd, "tty " + path, write_timeout);
}

std::unique_ptr<Transport> open_tcp(const std::string& host, std::uint16_t port, std::chrono::milliseconds connect_timeout,
                                    std::chrono::milliseconds write_timeout) {
  const std::string where = fmt::format("tcp {}:{}", host, port);
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_NUMERICSERV;
  addrinfo* list = nullptr;
  const std::string service = std::to_string(port);
  if (const int g = ::getaddrinfo(host.c_str(), service.c_str(), &hints, &list); g != 0)
    throw Error(fmt::format("{}: cannot resolve host: {}", where, ::gai_strerror(g)));
  std::string last_error = "no address";
  int fd = -1;
  for (addrinfo* a = list; a != nullptr && fd < 0; a = a->ai_next) {
    const int s = ::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC | SOCK_NONBLOCK, a->ai_protocol);
    if (s < 0) {
      last_error = errno_text(errno);
      continue;
    }
    int r = ::connect(s, a->ai_addr, a->ai_addrlen);
    if (r != 0 && errno == EINPROGRESS) {
      pollfd p{s, POLLOUT, 0};
      r = ::poll(&p, 1, static_cast<int>(connect_timeout.count()));
      if (r == 0) {
        last_error = fmt::format("no connection within {} ms", connect_timeout.count());
        ::close(s);
        continue;
      }
      int err = 0;
      socklen_t len = sizeof err;
      ::getsockopt(s, SOL_SOCKET, SO_ERROR, &err, &len);
      r = err == 0 ? 0 : -1;
      errno = err;
    }
    if (r != 0) {
      last_error = errno == ECONNREFUSED ? "connection refused (is the server, e.g. QEMU with -serial tcp:..., running?)"
                                         : errno_text(errno);
      ::close(s);
      continue;
    }
    fd = s;
  }
  ::freeaddrinfo(list);
  if (fd < 0) throw Error(fmt::format("{}: {}", where, last_error));
  int one = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);  // commands go out at once
  return std::make_unique<FdTransport>(FdTransport::Kind::kSocket, fd, fd, where, write_timeout);
}

std::unique_ptr<Transport> open_process(const std::vector<std::string>& argv, std::chrono::milliseconds write_timeout) {
  if (argv.empty() || argv[0].empty()) throw Error("exec: no program given (exec:PROGRAM ARGS...)");
  int to_child[2], from_child[2];
  if (::pipe2(to_child, O_CLOEXEC) != 0) throw Error("exec: pipe failed: " + errno_text(errno));
  if (::pipe2(from_child, O_CLOEXEC) != 0) {
    ::close(to_child[0]);
    ::close(to_child[1]);
    throw Error("exec: pipe failed: " + errno_text(errno));
  }
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, to_child[0], STDIN_FILENO);
  posix_spawn_file_actions_adddup2(&actions, from_child[1], STDOUT_FILENO);
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  posix_spawnattr_t attr;
  posix_spawnattr_init(&attr);
  posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETPGROUP);
  posix_spawnattr_setpgroup(&attr, 0);  // its own group: closing can signal everything it started
  pid_t pid = 0;
  const int r = ::posix_spawnp(&pid, argv[0].c_str(), &actions, &attr, args.data(), environ);
  posix_spawnattr_destroy(&attr);
  posix_spawn_file_actions_destroy(&actions);
  ::close(to_child[0]);
  ::close(from_child[1]);
  if (r != 0) {
    ::close(to_child[1]);
    ::close(from_child[0]);
    throw Error(fmt::format("exec: cannot run '{}': {}", argv[0], errno_text(r)));
  }
  set_nonblocking(to_child[1]);
  set_nonblocking(from_child[0]);
  std::string description = "exec";
  for (const std::string& a : argv) description += " " + a;
  return std::make_unique<ProcessTransport>(pid, from_child[0], to_child[1], description, write_timeout);
}

std::string find_fw_sim(const std::string& configured) {
  constexpr const char* kName = "magtrack-fw-sim";
  if (!configured.empty()) {
    if (executable(configured)) return configured;
    throw Error(fmt::format("sim: '{}' is not an executable file", configured));
  }
  if (const char* env = std::getenv("MAGTRACK_FW_SIM"); env != nullptr && *env != '\0') {
    if (executable(env)) return env;
    throw Error(fmt::format("sim: MAGTRACK_FW_SIM='{}' is not an executable file", env));
  }
  std::vector<std::filesystem::path> looked;
  std::error_code ec;
  const std::filesystem::path self = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    const std::filesystem::path dir = self.parent_path();
    for (const std::filesystem::path& p : {dir / kName, dir / ".." / "firmware-host" / kName,
                                           dir / ".." / ".." / "firmware-host" / kName}) {
      looked.push_back(p.lexically_normal());
      if (executable(p)) return p.lexically_normal().string();
    }
  }
  if (const char* path = std::getenv("PATH"); path != nullptr) {
    std::string_view rest = path;
    while (!rest.empty()) {
      const std::size_t colon = rest.find(':');
      const std::string_view dir = rest.substr(0, colon);
      rest = colon == std::string_view::npos ? std::string_view{} : rest.substr(colon + 1);
      if (dir.empty()) continue;
      const std::filesystem::path p = std::filesystem::path(dir) / kName;
      if (executable(p)) return p.string();
    }
  }
  std::string where;
  for (const auto& p : looked) where += " " + p.string() + ",";
  throw Error(fmt::format("sim: magtrack-fw-sim not found (looked at{} and on PATH): it is built and installed with "
                          "the tools; put it on PATH, or set MAGTRACK_FW_SIM to the program",
                          where));
}

}  // namespace magtrack
