// magtrack-fw-sim --listen pty: the simulated board's serial link on a pseudo-terminal, as a USB board
// appears as /dev/ttyACM0. The board holds the master side; a host opens the slave (its path is printed,
// `tty:/dev/pts/N` for magtrack-cli) and closes it when done, and the next host that opens it talks to
// the same board. While no host has it open the board's output is dropped, as with --listen tcp.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "sim/host/host_link.hpp"

namespace magtrack::fw::sim {

class PtyListener {
 public:
  using Io = HostLink::Io;

  // Creates the pseudo-terminal; throws std::runtime_error saying why when it cannot.
  explicit PtyListener(Io& io);
  ~PtyListener();
  PtyListener(const PtyListener&) = delete;
  PtyListener& operator=(const PtyListener&) = delete;

  const std::string& path() const { return path_; }  // the slave, e.g. /dev/pts/3
  bool connected() const { return connected_; }
  std::uint64_t connections() const { return connections_; }

  // Waits up to timeout_ms for bytes from the host (or for one to open the slave), and moves them into the board.
  void pump_in(int timeout_ms);
  // Sends what the board wrote (at board time now_ms) to the host, or drops it when none has the slave open.
  void pump_out(std::uint64_t now_ms);
  void set_faults(LinkFaults* faults) { link_.set_faults(faults); }

 private:
  bool host_present();  // a host has the slave open (the master sees no hang-up)
  bool write_to_host(const std::uint8_t* data, std::size_t n);

  HostLink link_;
  int master_ = -1;
  std::string path_;
  bool connected_ = false;
  std::uint64_t connections_ = 0;
};

}  // namespace magtrack::fw::sim
