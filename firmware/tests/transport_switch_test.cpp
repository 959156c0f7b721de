// Output follows the connected link; input comes from both.
#include "util/transport_switch.hpp"

#include <gtest/gtest.h>

#include "util/ring_buffer.hpp"

namespace magtrack::fw {
namespace {

class Pluggable final : public hw::ByteTransport {
 public:
  std::size_t writable() const override { return ring.writable(); }
  std::size_t write(const std::uint8_t* d, std::size_t n) override { return ring.write(d, n); }
  std::size_t read(std::uint8_t* d, std::size_t n) override { return ring.read(d, n); }
  bool connected() const override { return plugged; }
  util::RingTransport<64, 64> ring;
  bool plugged = false;
};

TEST(TransportSwitch, WritesGoToThePrimaryOnlyWhileConnected) {
  Pluggable usb;
  util::RingTransport<64, 64> uart;
  util::TransportSwitch sw(usb, uart);
  const std::uint8_t a[2] = {1, 2};
  sw.write(a, 2);
  EXPECT_EQ(uart.pending(), 2u);
  EXPECT_EQ(usb.ring.pending(), 0u);
  usb.plugged = true;
  EXPECT_TRUE(sw.on_primary());
  sw.write(a, 1);
  EXPECT_EQ(usb.ring.pending(), 1u);
  EXPECT_EQ(uart.pending(), 2u);
}

TEST(TransportSwitch, ReadsFromBoth) {
  Pluggable usb;
  util::RingTransport<64, 64> uart;
  util::TransportSwitch sw(usb, uart);
  const std::uint8_t x[2] = {'a', 'b'}, y[1] = {'c'};
  usb.ring.host_send(x, 2);
  uart.host_send(y, 1);
  std::uint8_t got[8] = {};
  EXPECT_EQ(sw.read(got, 8), 3u);
  EXPECT_EQ(got[0], 'a');
  EXPECT_EQ(got[2], 'c');
}

}  // namespace
}  // namespace magtrack::fw
