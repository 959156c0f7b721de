// The host port and usbfs URB model (sim/host/usb_host_port) against the firmware's real CDC-ACM class:
// enumeration as Linux does it, control URBs, bulk URBs both ways with usbfs's completion rules,
// discard, halt and unplug. The umockdev server (sim/host/usb_sim_main.cpp) is built on exactly this.
#include "sim/host/usb_host_port.hpp"

#include <gtest/gtest.h>

#include <cerrno>
#include <string>
#include <vector>

#include "drivers/usb_cdc_acm.hpp"

namespace magtrack::fw::sim {
namespace {

using Bytes = std::vector<std::uint8_t>;
using Urb = UrbQueue::Urb;

Bytes setup_packet(std::uint8_t type, std::uint8_t request, std::uint16_t value, std::uint16_t index,
                   std::uint16_t length) {
  return {type,
          request,
          static_cast<std::uint8_t>(value),
          static_cast<std::uint8_t>(value >> 8),
          static_cast<std::uint8_t>(index),
          static_cast<std::uint8_t>(index >> 8),
          static_cast<std::uint8_t>(length),
          static_cast<std::uint8_t>(length >> 8)};
}

class UsbHostPortTest : public ::testing::Test {
 protected:
  void SetUp() override {
    cdc.set_vbus(true);
    ASSERT_TRUE(port.attached()) << "the pull-up follows VBUS";
    std::string why;
    ASSERT_TRUE(port.enumerate(7, descriptors, why)) << why;
  }

  Urb control_urb(const Bytes& setup, std::uint64_t tag = 1) {
    Urb u;
    u.tag = tag;
    u.type = UrbQueue::Type::kControl;
    u.data = setup;
    u.data.resize(8u + static_cast<std::size_t>(setup[6] | (setup[7] << 8)));
    return u;
  }
  Urb bulk(std::uint8_t ep, Bytes data, std::uint64_t tag) {
    Urb u;
    u.tag = tag;
    u.type = UrbQueue::Type::kBulk;
    u.endpoint = ep;
    u.data = std::move(data);
    return u;
  }
  void open_port() {  // SET_CONTROL_LINE_STATE(DTR | RTS) to interface 0, as libmagtrack does
    ASSERT_EQ(urbs.submit(control_urb(setup_packet(0x21, 0x22, 3, 0, 0))), 0);
    const auto done = urbs.reap();
    ASSERT_TRUE(done.has_value());
    ASSERT_EQ(done->status, 0);
    ASSERT_TRUE(cdc.connected());
  }
  // The firmware's main loop: poll() starts the next IN packet; then the host controller moves packets.
  void run_device() {
    for (int i = 0; i < 200; ++i) {
      cdc.poll();
      urbs.pump();
    }
  }

  UsbHostPort port{cdc};
  drivers::UsbCdcAcm cdc{port, "0123456789ABCDEF01234567"};
  UrbQueue urbs{port};
  Bytes descriptors;
};

TEST_F(UsbHostPortTest, EnumerationReadsTheFirmwaresDescriptorsAndConfiguresIt) {
  EXPECT_EQ(port.address(), 7);
  ASSERT_EQ(descriptors.size(), 18u + 67u);
  EXPECT_EQ(descriptors[8] | (descriptors[9] << 8), drivers::UsbCdcAcm::kVendorId);
  EXPECT_EQ(descriptors[10] | (descriptors[11] << 8), drivers::UsbCdcAcm::kProductId);
  EXPECT_EQ(descriptors[18 + 1], 2) << "the configuration descriptor follows the device descriptor";
  EXPECT_TRUE(cdc.configured());
}

TEST_F(UsbHostPortTest, ControlUrbReadsTheSerialNumberString) {
  const std::uint8_t i_serial = descriptors[16];
  ASSERT_NE(i_serial, 0);
  ASSERT_EQ(urbs.submit(control_urb(setup_packet(0x80, 6, static_cast<std::uint16_t>(0x0300 | i_serial), 0x0409, 255))), 0);
  const auto u = urbs.reap();
  ASSERT_TRUE(u.has_value());
  ASSERT_EQ(u->status, 0);
  ASSERT_EQ(u->actual, 2u + 2u * 24u);
  std::string text;
  for (std::size_t i = 8 + 2; i < 8 + u->actual; i += 2) text += static_cast<char>(u->data[i]);
  EXPECT_EQ(text, "0123456789ABCDEF01234567");
}

TEST_F(UsbHostPortTest, UnsupportedRequestStallsAsEpipe) {
  ASSERT_EQ(urbs.submit(control_urb(setup_packet(0x80, 6, 0x0F00, 0, 64))), 0);  // no BOS descriptor
  const auto u = urbs.reap();
  ASSERT_TRUE(u.has_value());
  EXPECT_EQ(u->status, -EPIPE);
  // The next SETUP clears the control endpoint's stall.
  ASSERT_EQ(urbs.submit(control_urb(setup_packet(0x80, 6, 0x0100, 0, 18))), 0);
  EXPECT_EQ(urbs.reap()->status, 0);
}

TEST_F(UsbHostPortTest, BulkInUrbCompletesOnTheShortPacketWithEveryByteInOrder) {
  open_port();
  Bytes sent(150);
  for (std::size_t i = 0; i < sent.size(); ++i) sent[i] = static_cast<std::uint8_t>(i * 7);
  ASSERT_EQ(cdc.write(sent.data(), sent.size()), sent.size());
  ASSERT_EQ(urbs.submit(bulk(0x81, Bytes(4096), 10)), 0);
  run_device();
  const auto u = urbs.reap();
  ASSERT_TRUE(u.has_value()) << "64 + 64 + 22: the short packet ends the URB";
  EXPECT_EQ(u->status, 0);
  ASSERT_EQ(u->actual, sent.size());
  EXPECT_EQ(Bytes(u->data.begin(), u->data.begin() + 150), sent);
}

TEST_F(UsbHostPortTest, NothingMovesWithoutAnUrbAndOrderHoldsAcrossUrbs) {
  open_port();
  const std::string line = "a line the host was not yet reading\n";
  cdc.write(reinterpret_cast<const std::uint8_t*>(line.data()), line.size());
  run_device();
  EXPECT_FALSE(urbs.reapable()) << "no URB: the endpoint NAKs and the packet waits";
  ASSERT_EQ(urbs.submit(bulk(0x81, Bytes(64), 1)), 0);
  ASSERT_EQ(urbs.submit(bulk(0x81, Bytes(64), 2)), 0);
  run_device();
  const auto first = urbs.reap();
  ASSERT_TRUE(first.has_value());
  EXPECT_EQ(first->tag, 1u);
  EXPECT_EQ(std::string(first->data.begin(), first->data.begin() + static_cast<long>(first->actual)), line);
  EXPECT_FALSE(urbs.reapable()) << "the second URB waits for more data";
  EXPECT_EQ(urbs.pending(), 1u);
}

TEST_F(UsbHostPortTest, BulkOutUrbDeliversACommandToTheFirmware) {
  open_port();
  std::string command(150, 'x');
  command += "\n";
  ASSERT_EQ(urbs.submit(bulk(0x01, Bytes(command.begin(), command.end()), 3)), 0);
  std::string got;
  for (int i = 0; i < 10 && got.size() < command.size(); ++i) {
    std::uint8_t buf[512];
    const std::size_t n = cdc.read(buf, sizeof buf);  // reading re-arms the endpoint
    got.append(reinterpret_cast<const char*>(buf), n);
    urbs.pump();
  }
  EXPECT_EQ(got, command);
  const auto u = urbs.reap();
  ASSERT_TRUE(u.has_value());
  EXPECT_EQ(u->status, 0);
  EXPECT_EQ(u->actual, command.size());
}

TEST_F(UsbHostPortTest, DiscardCompletesWithEnoentAndUnknownUrbsAreRefused) {
  open_port();
  ASSERT_EQ(urbs.submit(bulk(0x81, Bytes(4096), 5)), 0);
  EXPECT_FALSE(urbs.discard(99));
  EXPECT_TRUE(urbs.discard(5));
  const auto u = urbs.reap();
  ASSERT_TRUE(u.has_value());
  EXPECT_EQ(u->tag, 5u);
  EXPECT_EQ(u->status, -ENOENT);
  EXPECT_FALSE(urbs.discard(5)) << "already completed";
}

TEST_F(UsbHostPortTest, HaltedEndpointFailsItsUrbsWithEpipe) {
  open_port();
  ASSERT_EQ(urbs.submit(control_urb(setup_packet(0x02, 3, 0, 0x81, 0))), 0);  // SET_FEATURE(ENDPOINT_HALT)
  ASSERT_EQ(urbs.reap()->status, 0);
  ASSERT_EQ(urbs.submit(bulk(0x81, Bytes(64), 6)), 0);
  const auto u = urbs.reap();
  ASSERT_TRUE(u.has_value());
  EXPECT_EQ(u->status, -EPIPE);
  ASSERT_EQ(urbs.submit(control_urb(setup_packet(0x02, 1, 0, 0x81, 0))), 0);  // CLEAR_FEATURE
  ASSERT_EQ(urbs.reap()->status, 0);
  EXPECT_FALSE(port.halted(0x81));
}

TEST_F(UsbHostPortTest, UnplugCompletesPendingUrbsWithEnodevAndRefusesNewOnes) {
  open_port();
  ASSERT_EQ(urbs.submit(bulk(0x81, Bytes(4096), 1)), 0);
  ASSERT_EQ(urbs.submit(bulk(0x81, Bytes(4096), 2)), 0);
  urbs.unplug();
  for (std::uint64_t tag : {1u, 2u}) {
    const auto u = urbs.reap();
    ASSERT_TRUE(u.has_value());
    EXPECT_EQ(u->tag, tag);
    EXPECT_EQ(u->status, -ENODEV);
  }
  EXPECT_EQ(urbs.submit(bulk(0x81, Bytes(64), 3)), ENODEV);
}

TEST(UsbHostPort, ADeviceWithoutVbusIsNotThereToEnumerate) {
  struct Board {
    UsbHostPort port{cdc};
    drivers::UsbCdcAcm cdc{port, "X"};
  } board;
  std::vector<std::uint8_t> d;
  std::string why;
  EXPECT_FALSE(board.port.attached());
  EXPECT_FALSE(board.port.enumerate(1, d, why));
  EXPECT_NE(why.find("pull-up"), std::string::npos) << why;
}

}  // namespace
}  // namespace magtrack::fw::sim
