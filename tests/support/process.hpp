// Test helper: a program run in the background (posix_spawn), its stdout and stderr in files, ended by
// SIGTERM (then SIGKILL) when the test is done; and waiting for a TCP listener by connecting, with a
// bounded deadline, so tests wait for events and never for fixed durations.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <fcntl.h>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

extern char** environ;

namespace magtrack::testing {

inline std::string slurp_file(const std::filesystem::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

class BackgroundProcess {
 public:
  // Starts argv[0] in `dir` with stdin from /dev/null, stdout and stderr into out_file / err_file.
  BackgroundProcess(const std::vector<std::string>& argv, const std::filesystem::path& dir,
                    const std::filesystem::path& out_file, const std::filesystem::path& err_file)
      : err_file_(err_file) {
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addchdir_np(&fa, dir.c_str());
    posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_addopen(&fa, 1, out_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    posix_spawn_file_actions_addopen(&fa, 2, err_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    std::vector<char*> args;
    for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
    args.push_back(nullptr);
    if (posix_spawn(&pid_, args[0], &fa, nullptr, args.data(), environ) != 0) pid_ = -1;
    posix_spawn_file_actions_destroy(&fa);
  }
  ~BackgroundProcess() { stop(); }
  BackgroundProcess(const BackgroundProcess&) = delete;
  BackgroundProcess& operator=(const BackgroundProcess&) = delete;

  bool started() const { return pid_ > 0; }
  pid_t pid() const { return pid_; }
  std::string stderr_text() const { return slurp_file(err_file_); }

  // True (with its exit status) when the process has ended; false while it runs.
  bool exited(int& exit_code) {
    if (pid_ <= 0) return reaped_ ? (exit_code = code_, true) : false;
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) != pid_) return false;
    reap(status);
    exit_code = code_;
    return true;
  }
  // Waits for the process to end, at most `limit`; its exit code, or -1 if it did not end in time.
  int wait(std::chrono::seconds limit) {
    const auto end = std::chrono::steady_clock::now() + limit;
    int code = -1;
    while (!exited(code)) {
      if (std::chrono::steady_clock::now() > end) return -1;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return code;
  }
  // SIGTERM, then SIGKILL if it has not ended within 10 s. Returns the exit code (-1: killed).
  int stop() {
    if (pid_ <= 0) return code_;
    ::kill(pid_, SIGTERM);
    if (const int c = wait(std::chrono::seconds(10)); c != -1 || reaped_) return c;
    ::kill(pid_, SIGKILL);
    int status = 0;
    ::waitpid(pid_, &status, 0);
    reap(status);
    return -1;
  }

 private:
  void reap(int status) {
    code_ = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    reaped_ = true;
    pid_ = -1;
  }
  std::filesystem::path err_file_;
  pid_t pid_ = -1;
  int code_ = -1;
  bool reaped_ = false;
};

// A TCP port that was free a moment ago (bound to port 0, then closed): the caller retries if it is
// taken by the time it binds it.
inline std::uint16_t free_tcp_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  if (fd < 0 || ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    if (fd >= 0) ::close(fd);
    return 0;
  }
  ::close(fd);
  return ntohs(a.sin_port);
}

// Connects to 127.0.0.1:port until it accepts (true) or `limit` passes (false); the probe connection
// is closed at once.
inline bool wait_for_listener(std::uint16_t port, std::chrono::seconds limit, BackgroundProcess* server = nullptr) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < end) {
    int code = 0;
    if (server != nullptr && server->exited(code)) return false;
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = htons(port);
    const bool ok = ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
    ::close(fd);
    if (ok) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

}  // namespace magtrack::testing
