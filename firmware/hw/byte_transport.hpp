// A byte stream to and from the host (USB CDC later; UART and a ring buffer now).
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::fw::hw {

class ByteTransport {
 public:
  virtual ~ByteTransport() = default;

  // Bytes that write() would accept right now without dropping any.
  virtual std::size_t writable() const = 0;
  // Queues up to n bytes; returns how many were taken.
  virtual std::size_t write(const std::uint8_t* data, std::size_t n) = 0;
  // Takes up to n received bytes; returns how many.
  virtual std::size_t read(std::uint8_t* data, std::size_t n) = 0;
  // Whether a host is listening (e.g. a USB port opened). Always true for a wire.
  virtual bool connected() const { return true; }
  // What the link can carry, in bytes per second; 0 when no line rate limits it (USB, a buffer).
  virtual std::uint32_t bytes_per_second() const { return 0; }

 protected:
  ByteTransport() = default;
  ByteTransport(const ByteTransport&) = default;
  ByteTransport& operator=(const ByteTransport&) = default;
};

}  // namespace magtrack::fw::hw
