#include "sim/host/pty_listener.hpp"

#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>

namespace magtrack::fw::sim {

PtyListener::PtyListener(Io& io) : link_(io) {
  master_ = ::posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (master_ < 0 || ::grantpt(master_) != 0 || ::unlockpt(master_) != 0) {
    const std::string why = std::strerror(errno);
    if (master_ >= 0) ::close(master_);
    throw std::runtime_error("--listen pty: cannot create a pseudo-terminal: " + why);
  }
  char name[128];
  if (::ptsname_r(master_, name, sizeof name) != 0) {
    ::close(master_);
    throw std::runtime_error("--listen pty: no name for the pseudo-terminal");
  }
  path_ = name;
  // Raw bytes both ways from the first open on (a host sets raw mode itself too): the frames hold CR,
  // LF, 0xFF and every other byte a line discipline would act on.
  termios t{};
  if (::tcgetattr(master_, &t) == 0) {
    ::cfmakeraw(&t);
    ::tcsetattr(master_, TCSANOW, &t);
  }
}

PtyListener::~PtyListener() {
  if (master_ >= 0) ::close(master_);
}

// Linux's master side reports a hang-up while no process has the slave open.
bool PtyListener::host_present() {
  pollfd p{master_, 0, 0};
  return ::poll(&p, 1, 0) >= 0 && (p.revents & POLLHUP) == 0;
}

void PtyListener::pump_in(int timeout_ms) {
  const bool present = host_present();
  if (present && !connected_) {  // a new host: what the board wrote meanwhile is stale for it
    connected_ = true;
    ++connections_;
    link_.host_arrived();
  } else if (!present && connected_) {
    connected_ = false;
    link_.host_left();
  }
  if (!connected_) {  // nothing to wait on but time: the hang-up stays until a host opens the slave
    if (timeout_ms > 0) ::poll(nullptr, 0, timeout_ms);
    return;
  }
  pollfd p{master_, POLLIN, 0};
  if (::poll(&p, 1, timeout_ms) > 0 && (p.revents & POLLIN) != 0) {
    std::uint8_t in[512];
    const ssize_t n = ::read(master_, in, sizeof in);
    if (n > 0) link_.from_host(in, static_cast<std::size_t>(n));
  }
  link_.feed_backlog();
}

// A host that stops reading fills the pty's buffer: wait for it at most 2 s, then drop what is left.
bool PtyListener::write_to_host(const std::uint8_t* out, std::size_t n) {
  for (std::size_t sent = 0; sent < n;) {
    const ssize_t w = ::write(master_, out + sent, n - sent);
    if (w > 0) {
      sent += static_cast<std::size_t>(w);
      continue;
    }
    if (w < 0 && errno == EINTR) continue;
    pollfd p{master_, POLLOUT, 0};
    if (w < 0 && errno == EAGAIN && ::poll(&p, 1, 2000) > 0 && (p.revents & POLLOUT) != 0) continue;
    break;
  }
  return true;  // the host stays (the hang-up check sees it leave)
}

void PtyListener::pump_out(std::uint64_t now_ms) {
  link_.to_host(now_ms, connected_, [this](const std::uint8_t* out, std::size_t n) { return write_to_host(out, n); });
}

}  // namespace magtrack::fw::sim
