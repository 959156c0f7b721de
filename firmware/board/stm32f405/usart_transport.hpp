// USART1 console (PB6 TX / PB7 RX, AF7, 8N1). Receive is interrupt driven: every byte goes from the
// data register into the receive ring in USART1_IRQHandler, so none is lost while a task blocks
// (a sensor tick takes ~0.4 ms, 4 byte times at 115200). Transmit is polled: poll() moves queued
// bytes to the data register; call it from the main loop.
#pragma once

#include <cstdint>

#include "hw/byte_transport.hpp"
#include "util/ring_buffer.hpp"

namespace magtrack::fw::stm32 {

class UsartTransport final : public hw::ByteTransport {
 public:
  // One instance (it owns USART1 and its interrupt).
  UsartTransport(std::uint32_t apb2_hz, std::uint32_t baud);
  std::size_t writable() const override { return tx_.free(); }
  std::size_t write(const std::uint8_t* data, std::size_t n) override { return tx_.push(data, n); }
  std::size_t read(std::uint8_t* data, std::size_t n) override { return rx_.pop(data, n); }
  std::uint32_t bytes_per_second() const override { return baud_ / 10; }  // 8N1: 10 bits a byte
  void poll();

  // The interrupt handler's work: the received byte into the ring, overruns counted.
  void on_interrupt();
  std::uint32_t rx_overruns() const { return rx_overruns_; }  // bytes lost in the USART (ORE)
  std::uint32_t rx_dropped() const { return rx_dropped_; }    // bytes lost because the ring was full

 private:
  util::RingBuffer<2048> tx_;
  util::RingBuffer<256> rx_;
  std::uint32_t baud_;
  volatile std::uint32_t rx_overruns_ = 0;
  volatile std::uint32_t rx_dropped_ = 0;
};

}  // namespace magtrack::fw::stm32
