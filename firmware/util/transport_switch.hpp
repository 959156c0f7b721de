// Two byte transports behind one: output goes to the primary while it is connected (USB with the port
// open), else to the fallback (the UART); input is taken from both. The console and the sampler
// thus follow the host to whichever link it uses.
#pragma once

#include "hw/byte_transport.hpp"

namespace magtrack::fw::util {

class TransportSwitch final : public hw::ByteTransport {
 public:
  TransportSwitch(hw::ByteTransport& primary, hw::ByteTransport& fallback) : primary_(primary), fallback_(fallback) {}

  std::size_t writable() const override { return active().writable(); }
  std::size_t write(const std::uint8_t* data, std::size_t n) override { return active().write(data, n); }
  std::size_t read(std::uint8_t* data, std::size_t n) override {
    const std::size_t got = primary_.read(data, n);
    return got + fallback_.read(data + got, n - got);
  }
  bool connected() const override { return primary_.connected() || fallback_.connected(); }
  std::uint32_t bytes_per_second() const override { return active().bytes_per_second(); }
  bool on_primary() const { return primary_.connected(); }

 private:
  hw::ByteTransport& active() const { return primary_.connected() ? primary_ : fallback_; }
  hw::ByteTransport& primary_;
  hw::ByteTransport& fallback_;
};

}  // namespace magtrack::fw::util
