// ChunkRing: a lock-free single-producer / single-consumer ring of byte chunks, each with the host
// time it arrived. The USB reader thread pushes what each bulk-IN transfer brought; Transport::read()
// pops. Fixed memory, allocated once: slots x slot_bytes. When the consumer falls behind and the ring is
// full, new bytes are dropped and counted (bytes_dropped), never blocking the producer or overwriting
// bytes the consumer may be reading.
//
// Waiting: wait_readable() sleeps on an eventfd until the producer pushes or notify() is called (used to
// wake the consumer on a disconnect). The producer writes the eventfd only when the consumer has said
// it is waiting, so a busy stream costs no system call per chunk. Linux only (eventfd).
#pragma once

#include "magtrack/export.hpp"

#include <poll.h>
#include <sys/eventfd.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <vector>

#include "magtrack/error.hpp"

namespace magtrack {

class MAGTRACK_EXPORT ChunkRing {
 public:
  // slots: number of chunks the ring holds (>= 2); slot_bytes: the most bytes one slot holds (a longer
  // push is split over several slots).
  ChunkRing(std::size_t slots, std::size_t slot_bytes)
      : slot_bytes_(slot_bytes), slots_(slots), data_(slots * slot_bytes), meta_(slots) {
    if (slots < 2 || slot_bytes == 0) throw Error("ChunkRing: needs >= 2 slots of >= 1 byte");
    event_fd_ = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
    if (event_fd_ < 0) throw Error("ChunkRing: eventfd failed");
  }
  ~ChunkRing() { ::close(event_fd_); }
  ChunkRing(const ChunkRing&) = delete;
  ChunkRing& operator=(const ChunkRing&) = delete;

  // Producer: stores `bytes` stamped with time_ns. Returns false if some or all of them were dropped
  // (ring full); they are counted in bytes_dropped().
  bool push(std::span<const std::uint8_t> bytes, std::uint64_t time_ns) noexcept {
    bool all = true;
    std::size_t head = head_.load(std::memory_order_relaxed);
    while (!bytes.empty()) {
      const std::size_t next = (head + 1) % slots_;
      if (next == tail_.load(std::memory_order_acquire)) {  // full: drop the rest
        dropped_.fetch_add(bytes.size(), std::memory_order_relaxed);
        all = false;
        break;
      }
      const std::size_t n = std::min(bytes.size(), slot_bytes_);
      std::memcpy(data_.data() + head * slot_bytes_, bytes.data(), n);
      meta_[head] = Meta{n, time_ns};
      bytes = bytes.subspan(n);
      head = next;
      head_.store(head, std::memory_order_release);
    }
    wake_if_waiting();
    return all;
  }

  // Consumer: copies up to out.size() bytes from the oldest chunks; time_ns is set to the arrival time
  // of the last chunk any of them came from. Returns the number of bytes copied (0: empty).
  std::size_t pop(std::span<std::uint8_t> out, std::uint64_t& time_ns) noexcept {
    std::size_t copied = 0;
    std::size_t tail = tail_.load(std::memory_order_relaxed);
    while (copied < out.size()) {
      if (tail == head_.load(std::memory_order_acquire)) break;
      const Meta& m = meta_[tail];
      const std::size_t n = std::min(out.size() - copied, m.size - offset_);
      std::memcpy(out.data() + copied, data_.data() + tail * slot_bytes_ + offset_, n);
      copied += n;
      offset_ += n;
      time_ns = m.time_ns;
      if (offset_ == m.size) {
        offset_ = 0;
        tail = (tail + 1) % slots_;
        tail_.store(tail, std::memory_order_release);
      }
    }
    return copied;
  }

  bool empty() const noexcept {
    return tail_.load(std::memory_order_acquire) == head_.load(std::memory_order_acquire);
  }

  // Consumer: returns when data is there, notify() was called, or the timeout passed (true if not empty).
  // A zero timeout (a busy-polling reader) makes no system call.
  bool wait_readable(std::chrono::microseconds timeout) noexcept {
    if (!empty()) return true;
    if (timeout.count() <= 0) return false;
    waiting_.store(true, std::memory_order_relaxed);
    std::atomic_thread_fence(std::memory_order_seq_cst);  // pairs with the producer's fence
    if (empty()) {
      pollfd p{event_fd_, POLLIN, 0};
      const auto ms = std::chrono::ceil<std::chrono::milliseconds>(timeout).count();
      (void)::poll(&p, 1, static_cast<int>(std::min<long long>(ms, 1 << 30)));
    }
    waiting_.store(false, std::memory_order_relaxed);
    std::uint64_t v = 0;
    (void)!::read(event_fd_, &v, sizeof v);  // reset (non-blocking)
    return !empty();
  }

  // Wakes a waiting consumer (from any thread), e.g. when the device went away.
  void notify() noexcept {
    const std::uint64_t one = 1;
    (void)!::write(event_fd_, &one, sizeof one);
  }

  std::uint64_t bytes_dropped() const noexcept { return dropped_.load(std::memory_order_relaxed); }
  std::size_t slot_count() const noexcept { return slots_; }
  std::size_t slot_bytes() const noexcept { return slot_bytes_; }

 private:
  struct Meta {
    std::size_t size = 0;
    std::uint64_t time_ns = 0;
  };
  void wake_if_waiting() noexcept {
    // head_ was stored before this fence, waiting_ is read after it: either the consumer sees the new
    // head in its re-check, or we see its waiting flag.
    std::atomic_thread_fence(std::memory_order_seq_cst);
    if (waiting_.load(std::memory_order_relaxed)) notify();
  }

  const std::size_t slot_bytes_;
  const std::size_t slots_;
  std::vector<std::uint8_t> data_;
  std::vector<Meta> meta_;
  alignas(64) std::atomic<std::size_t> head_{0};  // next slot the producer writes
  alignas(64) std::atomic<std::size_t> tail_{0};  // oldest slot the consumer has not finished
  std::size_t offset_ = 0;                        // consumer: bytes of slot tail_ already popped
  std::atomic<bool> waiting_{false};
  std::atomic<std::uint64_t> dropped_{0};
  int event_fd_ = -1;
};

}  // namespace magtrack
