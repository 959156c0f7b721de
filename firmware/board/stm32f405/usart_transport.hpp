// USART1 console (PB6 TX / PB7 RX, AF7, 115200 8N1), polled: the byte transport until USB CDC lands.
// poll() moves bytes between the data register and the ring buffers; call it from the USB task and
// whenever more output is queued.
#pragma once

#include <cstdint>

#include "util/ring_buffer.hpp"
#include "hw/byte_transport.hpp"

namespace magtrack::fw::stm32 {

class UsartTransport final : public hw::ByteTransport {
 public:
  UsartTransport(std::uint32_t apb2_hz, std::uint32_t baud);
  std::size_t writable() const override { return tx_.free(); }
  std::size_t write(const std::uint8_t* data, std::size_t n) override { return tx_.push(data, n); }
  std::size_t read(std::uint8_t* data, std::size_t n) override { return rx_.pop(data, n); }
  void poll();

 private:
  util::RingBuffer<2048> tx_;
  util::RingBuffer<256> rx_;
};

}  // namespace magtrack::fw::stm32
