// Fixed-capacity single-producer single-consumer byte FIFO (no heap). Capacity must be a power of two.
// The producer and the consumer may run in different contexts (an interrupt handler filling it, the
// main loop draining it): each index is written by one side only, and the release store of an index
// publishes the bytes before it (acquire on the other side), so no lock is needed.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>

#include "hw/byte_transport.hpp"

namespace magtrack::fw::util {

template <std::size_t Capacity>
class RingBuffer {
  static_assert(Capacity >= 2 && (Capacity & (Capacity - 1)) == 0, "capacity must be a power of two");
  static_assert(std::atomic<std::size_t>::is_always_lock_free);

 public:
  std::size_t size() const {
    return head_.load(std::memory_order_acquire) - tail_.load(std::memory_order_acquire);
  }
  std::size_t free() const { return Capacity - size(); }
  bool empty() const { return size() == 0; }
  static constexpr std::size_t capacity() { return Capacity; }

  // Producer: pushes up to n bytes; returns how many fitted.
  std::size_t push(const std::uint8_t* data, std::size_t n) {
    const std::size_t head = head_.load(std::memory_order_relaxed);
    const std::size_t room = Capacity - (head - tail_.load(std::memory_order_acquire));
    const std::size_t k = n < room ? n : room;
    for (std::size_t i = 0; i < k; ++i) buf_[(head + i) % Capacity] = data[i];
    head_.store(head + k, std::memory_order_release);
    return k;
  }
  // Consumer: pops up to n bytes; returns how many.
  std::size_t pop(std::uint8_t* data, std::size_t n) {
    const std::size_t tail = tail_.load(std::memory_order_relaxed);
    const std::size_t avail = head_.load(std::memory_order_acquire) - tail;
    const std::size_t k = n < avail ? n : avail;
    for (std::size_t i = 0; i < k; ++i) data[i] = buf_[(tail + i) % Capacity];
    tail_.store(tail + k, std::memory_order_release);
    return k;
  }
  // Consumer: drops everything queued.
  void clear() { tail_.store(head_.load(std::memory_order_acquire), std::memory_order_release); }

 private:
  std::uint8_t buf_[Capacity]{};
  std::atomic<std::size_t> head_{0};  // free-running counters: size = head - tail even across wrap-around
  std::atomic<std::size_t> tail_{0};
};

// A ByteTransport over two ring buffers: what the host-side tests (and a USB class driver) plug into.
// The device end writes frames to tx and reads commands from rx; the other end uses host_*().
template <std::size_t TxCapacity, std::size_t RxCapacity>
class RingTransport final : public hw::ByteTransport {
 public:
  std::size_t writable() const override { return tx_.free(); }
  std::size_t write(const std::uint8_t* data, std::size_t n) override { return tx_.push(data, n); }
  std::size_t read(std::uint8_t* data, std::size_t n) override { return rx_.pop(data, n); }

  std::size_t host_send(const std::uint8_t* data, std::size_t n) { return rx_.push(data, n); }
  std::size_t host_receive(std::uint8_t* data, std::size_t n) { return tx_.pop(data, n); }
  std::size_t pending() const { return tx_.size(); }

 private:
  RingBuffer<TxCapacity> tx_;
  RingBuffer<RxCapacity> rx_;
};

}  // namespace magtrack::fw::util
