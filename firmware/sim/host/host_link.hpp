// The host end of a simulated board's byte link, shared by --listen tcp and --listen pty: bytes from the
// host wait in a backlog until the board's small receive ring takes them; bytes from the board pass
// through the optional fault plan (--fault) on their way to the host, or are dropped while no host is there.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "sim/host/link_faults.hpp"
#include "util/ring_buffer.hpp"

namespace magtrack::fw::sim {

class HostLink {
 public:
  using Io = util::RingTransport<8192, 1024>;

  explicit HostLink(Io& io) : io_(io) {}

  void set_faults(LinkFaults* faults) { faults_ = faults; }
  bool planned_disconnect() const { return faults_ != nullptr && faults_->disconnected(); }

  // A new host: its fault plan starts again, and what the board wrote meanwhile is stale for it.
  void host_arrived() {
    if (faults_ != nullptr) faults_->restart();
    std::uint8_t junk[1024];
    while (io_.host_receive(junk, sizeof junk) != 0) {
    }
  }
  // What a host that left had still queued is not for the next one.
  void host_left() { backlog_.clear(); }

  // Bytes the host sent: queued, and as many as fit handed to the board.
  void from_host(const std::uint8_t* data, std::size_t n) {
    backlog_.insert(backlog_.end(), data, data + n);
    feed_backlog();
  }
  void feed_backlog() {
    if (backlog_.empty()) return;
    const std::size_t n = io_.host_send(backlog_.data(), backlog_.size());
    backlog_.erase(backlog_.begin(), backlog_.begin() + static_cast<std::ptrdiff_t>(n));
  }

  // Everything the board wrote, faults applied at board time now_ms, each chunk handed to
  // send(data, n) (which returns false to stop: the host is gone); dropped when host_present is false.
  template <class Send>
  void to_host(std::uint64_t now_ms, bool host_present, Send&& send) {
    feed_backlog();
    std::uint8_t board[1024];
    for (std::size_t got; (got = io_.host_receive(board, sizeof board)) != 0;) {
      if (!host_present) continue;
      const std::uint8_t* out = board;
      std::size_t n = got;
      if (faults_ != nullptr) {
        faulty_.clear();
        faults_->apply(board, got, now_ms, faulty_);
        out = faulty_.data();
        n = faulty_.size();
      }
      if (!send(out, n)) host_present = false;
    }
  }

 private:
  Io& io_;
  std::vector<std::uint8_t> backlog_;  // received, not yet taken by the board's receive ring
  std::vector<std::uint8_t> faulty_;   // the bytes after the faults
  LinkFaults* faults_ = nullptr;
};

}  // namespace magtrack::fw::sim
