// magtrack-fw-sim --listen tcp:HOST:PORT: the simulated board's serial link as a TCP server, one host at
// a time. A connection is a host opening the port; when it closes, the board keeps running (and keeps
// its settings and recordings) and the next connection talks to the same board. While no host is
// connected the board's output is dropped, as the firmware's USB port drops it while DTR is clear.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "sim/host/host_link.hpp"

namespace magtrack::fw::sim {

// "tcp:HOST:PORT" or "tcp:[v6]:PORT" -> host and port; false (with `error` set) when malformed.
bool parse_listen_spec(const std::string& spec, std::string& host, std::uint16_t& port, std::string& error);

class TcpListener {
 public:
  using Io = HostLink::Io;

  // Binds and listens; throws std::runtime_error saying why when it cannot (address in use, ...).
  TcpListener(const std::string& host, std::uint16_t port, Io& io);
  ~TcpListener();
  TcpListener(const TcpListener&) = delete;
  TcpListener& operator=(const TcpListener&) = delete;

  std::uint16_t port() const { return port_; }  // the bound port (useful with port 0)
  bool connected() const { return client_ >= 0; }
  std::uint64_t connections() const { return connections_; }

  // Waits up to timeout_ms for a connection or for bytes, accepts a waiting host when none is
  // connected, and moves what it sent into the board.
  void pump_in(int timeout_ms);
  // Sends what the board wrote (at board time now_ms) to the host, or drops it when none is connected.
  void pump_out(std::uint64_t now_ms);
  // The bytes to a host pass through `faults` (--fault); each connection starts its plan again, and a
  // planned disconnect closes the connection (the board runs on; the next host can connect).
  void set_faults(LinkFaults* faults) { link_.set_faults(faults); }

 private:
  void drop_client();
  bool send_to_host(const std::uint8_t* data, std::size_t n);

  HostLink link_;
  int listen_fd_ = -1;
  int client_ = -1;
  std::uint16_t port_ = 0;
  std::uint64_t connections_ = 0;
};

}  // namespace magtrack::fw::sim
