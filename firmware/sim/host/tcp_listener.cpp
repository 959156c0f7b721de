#include "sim/host/tcp_listener.hpp"

#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>

namespace magtrack::fw::sim {

bool parse_listen_spec(const std::string& spec, std::string& host, std::uint16_t& port, std::string& error) {
  const std::string prefix = "tcp:";
  if (spec.compare(0, prefix.size(), prefix) != 0) {
    error = "'" + spec + "': expected tcp:HOST:PORT (e.g. tcp:127.0.0.1:7700) or pty";
    return false;
  }
  const std::string rest = spec.substr(prefix.size());
  std::string port_text;
  if (!rest.empty() && rest[0] == '[') {
    const auto close = rest.find(']');
    if (close == std::string::npos || close + 1 >= rest.size() || rest[close + 1] != ':') {
      error = "'" + spec + "': expected tcp:[v6addr]:PORT";
      return false;
    }
    host = rest.substr(1, close - 1);
    port_text = rest.substr(close + 2);
  } else {
    const auto colon = rest.rfind(':');
    if (colon == std::string::npos || colon == 0) {
      error = "'" + spec + "': expected tcp:HOST:PORT (e.g. tcp:127.0.0.1:7700)";
      return false;
    }
    host = rest.substr(0, colon);
    port_text = rest.substr(colon + 1);
  }
  char* end = nullptr;
  errno = 0;
  const unsigned long p = port_text.empty() ? 70000ul : std::strtoul(port_text.c_str(), &end, 10);
  if (port_text.empty() || *end != '\0' || errno != 0 || p > 65535 || port_text[0] == '-' || port_text[0] == '+') {
    error = "'" + spec + "': the port must be a number 0..65535 (0: any free port)";
    return false;
  }
  port = static_cast<std::uint16_t>(p);
  return true;
}

TcpListener::TcpListener(const std::string& host, std::uint16_t port, Io& io) : link_(io) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
  addrinfo* found = nullptr;
  const std::string service = std::to_string(port);
  if (const int rc = ::getaddrinfo(host.c_str(), service.c_str(), &hints, &found); rc != 0)
    throw std::runtime_error("--listen " + host + ": " + ::gai_strerror(rc));
  std::string why = "no address";
  for (addrinfo* a = found; a != nullptr && listen_fd_ < 0; a = a->ai_next) {
    const int fd = ::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC, a->ai_protocol);
    if (fd < 0) continue;
    const int one = 1;
    ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (::bind(fd, a->ai_addr, a->ai_addrlen) == 0 && ::listen(fd, 4) == 0) {
      listen_fd_ = fd;
      sockaddr_storage bound{};
      socklen_t len = sizeof bound;
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &len);
      port_ = bound.ss_family == AF_INET6 ? ntohs(reinterpret_cast<sockaddr_in6*>(&bound)->sin6_port)
                                          : ntohs(reinterpret_cast<sockaddr_in*>(&bound)->sin_port);
    } else {
      why = std::strerror(errno);
      ::close(fd);
    }
  }
  ::freeaddrinfo(found);
  if (listen_fd_ < 0) throw std::runtime_error("--listen tcp:" + host + ":" + service + ": " + why);
}

TcpListener::~TcpListener() {
  drop_client();
  if (listen_fd_ >= 0) ::close(listen_fd_);
}

void TcpListener::drop_client() {
  if (client_ >= 0) ::close(client_);
  client_ = -1;
  link_.host_left();
}

void TcpListener::pump_in(int timeout_ms) {
  pollfd p{client_ >= 0 ? client_ : listen_fd_, POLLIN, 0};
  if (::poll(&p, 1, timeout_ms) > 0) {
    if (client_ < 0) {
      const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
      if (fd >= 0) {
        const int one = 1;
        ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        // Writes block for at most 2 s: a host that stops reading is dropped rather than stalling the board.
        const timeval limit{2, 0};
        ::setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &limit, sizeof limit);
        client_ = fd;
        ++connections_;
        link_.host_arrived();
      }
    } else {
      std::uint8_t in[512];
      const ssize_t n = ::recv(client_, in, sizeof in, MSG_DONTWAIT);
      if (n > 0) link_.from_host(in, static_cast<std::size_t>(n));
      else if (n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) drop_client();
    }
  }
  link_.feed_backlog();
}

bool TcpListener::send_to_host(const std::uint8_t* out, std::size_t n) {
  for (std::size_t sent = 0; sent < n;) {
    const ssize_t w = ::send(client_, out + sent, n - sent, MSG_NOSIGNAL);
    if (w > 0) {
      sent += static_cast<std::size_t>(w);
    } else if (!(w < 0 && errno == EINTR)) {
      drop_client();  // gone, or not reading for 2 s
      return false;
    }
  }
  if (link_.planned_disconnect()) {
    drop_client();
    return false;
  }
  return true;
}

void TcpListener::pump_out(std::uint64_t now_ms) {
  link_.to_host(now_ms, client_ >= 0, [this](const std::uint8_t* out, std::size_t n) { return send_to_host(out, n); });
}

}  // namespace magtrack::fw::sim
