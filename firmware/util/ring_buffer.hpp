// Fixed-capacity single-producer single-consumer byte FIFO (no heap). Capacity must be a power of two.
#pragma once

#include <cstddef>
#include <cstdint>

#include "hw/byte_transport.hpp"

namespace magtrack::fw::util {

template <std::size_t Capacity>
class RingBuffer {
  static_assert(Capacity >= 2 && (Capacity & (Capacity - 1)) == 0, "capacity must be a power of two");

 public:
  std::size_t size() const { return head_ - tail_; }
  std::size_t free() const { return Capacity - size(); }
  bool empty() const { return head_ == tail_; }
  static constexpr std::size_t capacity() { return Capacity; }

  // Pushes up to n bytes; returns how many fitted.
  std::size_t push(const std::uint8_t* data, std::size_t n) {
    std::size_t i = 0;
    for (; i < n && size() < Capacity; ++i) buf_[head_++ % Capacity] = data[i];
    return i;
  }
  std::size_t pop(std::uint8_t* data, std::size_t n) {
    std::size_t i = 0;
    for (; i < n && !empty(); ++i) data[i] = buf_[tail_++ % Capacity];
    return i;
  }

 private:
  std::uint8_t buf_[Capacity]{};
  std::size_t head_ = 0;  // free-running counters: size = head - tail even across wrap-around
  std::size_t tail_ = 0;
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
