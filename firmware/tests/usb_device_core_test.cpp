// The USB device core (Chapter 9) on its own, with no CDC: a small vendor function (one bulk pair, a
// vendor request with an IN reply and one with a long OUT data stage) against a fake controller that
// plays the host.
#include "drivers/usb_device_core.hpp"

#include <gtest/gtest.h>

#include "fake_usb_controller.hpp"

#include <cstdint>
#include <deque>
#include <string>
#include <vector>

namespace magtrack::fw {
namespace {

using testing::Bytes;
using FakeController = testing::FakeUsbController;

// A vendor-specific function: interface 0 with bulk 0x02 OUT and 0x83 IN.
class VendorFunction final : public drivers::UsbFunction {
 public:
  static constexpr std::uint8_t kDevice[18] = {18, 1, 0x00, 0x02, 0xFF, 0, 0, 64, 0x09, 0x12, 0x01, 0x00,
                                               0x00, 0x01, 1, 2, 0, 1};
  // Exactly 64 bytes: a reply of a whole packet, shorter than wLength, needs the closing ZLP.
  static constexpr std::uint8_t kConfig[64] = {9, 2, 64, 0, 1, 1, 0, 0x80, 50, 9, 4, 0, 0, 2, 0xFF, 0, 0, 0,
                                               7, 5, 0x02, 0x02, 64, 0, 0, 7, 5, 0x83, 0x02, 64, 0, 0,
                                               // a vendor descriptor padding the configuration to 64 bytes
                                               32, 0xFF};
  const char* strings[2] = {"vendor", "a product name that is long enough to take two packets"};
  drivers::UsbDescriptors d{kDevice, kConfig, sizeof kConfig, strings, 2};

  const drivers::UsbDescriptors& descriptors() const override { return d; }
  bool has_endpoint(std::uint8_t ep) const override { return ep == 0x02 || ep == 0x83; }
  void on_configured(bool c) override { configured.push_back(c); }
  bool on_class_request(drivers::UsbDeviceCore& core, const drivers::UsbSetup& s) override {
    ++class_requests;
    if (s.request_type == 0xC1 && s.request == 1) {  // vendor IN: a 3-byte answer
      core.reply(answer, sizeof answer, s.length);
      return true;
    }
    if (s.request_type == 0x41 && s.request == 2) return core.receive(s);  // vendor OUT with data
    return false;
  }
  void on_control_data(const drivers::UsbSetup& s, const std::uint8_t* data, std::size_t n) override {
    control_data.push_back({s.request, Bytes(data, data + n)});
  }
  void on_data_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override {
    data_out.push_back({ep, Bytes(data, data + n)});
  }
  void on_data_in_done(std::uint8_t ep) override { in_done.push_back(ep); }
  void on_halt(std::uint8_t ep, bool h) override { halts.push_back({ep, h}); }
  void on_suspend(bool s) override { suspends.push_back(s); }

  const std::uint8_t answer[3] = {7, 8, 9};
  std::vector<bool> configured, suspends;
  std::vector<std::pair<std::uint8_t, Bytes>> control_data, data_out;
  std::vector<std::uint8_t> in_done;
  std::vector<std::pair<std::uint8_t, bool>> halts;
  int class_requests = 0;
};

class UsbDeviceCoreTest : public ::testing::Test {
 protected:
  void SetUp() override { core.on_bus_reset(); }

  static Bytes setup(std::uint8_t type, std::uint8_t req, std::uint16_t value, std::uint16_t index, std::uint16_t length) {
    return {type, req, static_cast<std::uint8_t>(value), static_cast<std::uint8_t>(value >> 8), static_cast<std::uint8_t>(index),
            static_cast<std::uint8_t>(index >> 8), static_cast<std::uint8_t>(length), static_cast<std::uint8_t>(length >> 8)};
  }
  Bytes take_in0() {
    Bytes all;
    packets.clear();
    while (!usb.in[0].empty()) {
      Bytes p = usb.in[0].front();
      usb.in[0].pop_front();
      usb.pending[0] = false;
      packets.push_back(p.size());
      all.insert(all.end(), p.begin(), p.end());
      core.on_in_done(0);
    }
    return all;
  }
  Bytes control_read(std::uint8_t type, std::uint8_t req, std::uint16_t value, std::uint16_t length, std::uint16_t index = 0) {
    core.on_setup(setup(type, req, value, index, length).data());
    Bytes data = take_in0();
    core.on_out(0, nullptr, 0);
    return data;
  }
  // SETUP (no data stage); true when the device answered with its status ZLP and did not stall EP0.
  bool control_write(std::uint8_t type, std::uint8_t req, std::uint16_t value, std::uint16_t index = 0) {
    const std::size_t stalls = usb.stalls.size();
    core.on_setup(setup(type, req, value, index, 0).data());
    const Bytes status = take_in0();
    for (std::size_t i = stalls; i < usb.stalls.size(); ++i)
      if ((usb.stalls[i] & 0x7F) == 0) return false;
    return packets.size() == 1 && status.empty();
  }
  bool ep0_stalled_since(std::size_t n) const {
    for (std::size_t i = n; i < usb.stalls.size(); ++i)
      if (usb.stalls[i] == 0x80) return true;
    return false;
  }

  FakeController usb;
  VendorFunction fn;
  drivers::UsbDeviceCore core{usb, fn};
  std::vector<std::size_t> packets;
};

TEST_F(UsbDeviceCoreTest, ServesTheFunctionsDescriptors) {
  const Bytes d = control_read(0x80, 6, 0x0100, 64);
  ASSERT_EQ(d, Bytes(VendorFunction::kDevice, VendorFunction::kDevice + 18));
  // A whole-packet reply shorter than asked ends with a zero-length packet; asked for exactly 64, not.
  EXPECT_EQ(control_read(0x80, 6, 0x0200, 255).size(), 64u);
  EXPECT_EQ(packets, (std::vector<std::size_t>{64, 0}));
  control_read(0x80, 6, 0x0200, 64);
  EXPECT_EQ(packets, (std::vector<std::size_t>{64}));
  // Strings: the language list, then ASCII as UTF-16LE over two packets.
  EXPECT_EQ(control_read(0x80, 6, 0x0300, 255), (Bytes{4, 3, 0x09, 0x04}));
  const Bytes product = control_read(0x80, 6, 0x0302, 255);
  const std::string text = fn.strings[1];
  ASSERT_EQ(product.size(), 2 + 2 * text.size());
  EXPECT_EQ(product[0], product.size());
  EXPECT_EQ(product[1], 3);
  for (std::size_t i = 0; i < text.size(); ++i) EXPECT_EQ(product[2 + 2 * i], text[i]);
  EXPECT_EQ(packets.size(), 2u);
  // No string 3, no device qualifier (full speed only): request errors.
  const std::size_t stalls = usb.stalls.size();
  control_read(0x80, 6, 0x0303, 255);
  control_read(0x80, 6, 0x0600, 10);
  EXPECT_EQ(usb.stalls.size(), stalls + 4);  // EP0 IN and OUT, twice
  EXPECT_EQ(fn.class_requests, 0) << "standard requests never reach the function";
}

TEST_F(UsbDeviceCoreTest, AddressAndConfigurationFollowChapter9) {
  EXPECT_EQ(usb.address, 0);
  ASSERT_TRUE(control_write(0x00, 5, 9));
  EXPECT_EQ(usb.address, 9);
  EXPECT_EQ(control_read(0x80, 8, 0, 1), (Bytes{0}));
  EXPECT_FALSE(core.configured());
  // Endpoints of the function are unknown until configured (a request error in the Address state).
  EXPECT_FALSE(control_write(0x02, 3, 0, 0x83));
  ASSERT_TRUE(control_write(0x00, 9, 1));
  EXPECT_TRUE(core.configured());
  EXPECT_EQ(fn.configured, (std::vector<bool>{false, true}));  // the bus reset, then SET_CONFIGURATION(1)
  EXPECT_EQ(control_read(0x80, 8, 0, 1), (Bytes{1}));
  EXPECT_FALSE(control_write(0x00, 9, 2)) << "there is one configuration";
  EXPECT_EQ(control_read(0x80, 0, 0, 2), (Bytes{0, 0}));
  EXPECT_EQ(control_read(0x81, 0, 0, 2), (Bytes{0, 0}));
  EXPECT_EQ(control_read(0x81, 10, 0, 1), (Bytes{0}));
  EXPECT_TRUE(control_write(0x01, 11, 0));
  EXPECT_FALSE(control_write(0x01, 11, 1)) << "no alternate setting 1";
  // A bus reset deconfigures and returns to address 0.
  core.on_bus_reset();
  EXPECT_FALSE(core.configured());
  EXPECT_EQ(usb.address, 0);
  EXPECT_EQ(fn.configured.back(), false);
}

TEST_F(UsbDeviceCoreTest, EndpointHaltIsSetReportedAndCleared) {
  ASSERT_TRUE(control_write(0x00, 9, 1));
  EXPECT_EQ(control_read(0x82, 0, 0, 2, 0x83), (Bytes{0, 0}));
  ASSERT_TRUE(control_write(0x02, 3, 0, 0x83));  // SET_FEATURE(ENDPOINT_HALT)
  EXPECT_TRUE(core.halted(0x83));
  EXPECT_FALSE(core.halted(0x02));
  EXPECT_EQ(usb.stalls.back(), 0x83);
  EXPECT_EQ(control_read(0x82, 0, 0, 2, 0x83), (Bytes{1, 0}));
  ASSERT_TRUE(control_write(0x02, 1, 0, 0x83));  // CLEAR_FEATURE(ENDPOINT_HALT)
  EXPECT_FALSE(core.halted(0x83));
  EXPECT_EQ(usb.cleared, (std::vector<std::uint8_t>{0x83}));
  ASSERT_EQ(fn.halts.size(), 2u);
  EXPECT_EQ(fn.halts[0], std::make_pair(std::uint8_t{0x83}, true));
  EXPECT_EQ(fn.halts[1], std::make_pair(std::uint8_t{0x83}, false));
  // Not the function's endpoint, or not the halt feature: request errors. EP0's halt: accepted, no effect.
  EXPECT_FALSE(control_write(0x02, 3, 0, 0x81));
  EXPECT_FALSE(control_write(0x02, 3, 1, 0x83));
  EXPECT_TRUE(control_write(0x02, 3, 0, 0x00));
  EXPECT_FALSE(core.halted(0x00));
  // SET_CONFIGURATION again clears every halt.
  ASSERT_TRUE(control_write(0x02, 3, 0, 0x02));
  ASSERT_TRUE(control_write(0x00, 9, 1));
  EXPECT_FALSE(core.halted(0x02));
}

TEST_F(UsbDeviceCoreTest, ClassRequestsGoToTheFunctionWithTheirDataStages) {
  EXPECT_EQ(control_read(0xC1, 1, 0, 64), (Bytes{7, 8, 9}));
  EXPECT_EQ(control_read(0xC1, 1, 0, 2), (Bytes{7, 8})) << "truncated to wLength";
  // A 100-byte OUT data stage in two packets, handed over once complete, then the status ZLP.
  Bytes payload(100);
  for (std::size_t i = 0; i < payload.size(); ++i) payload[i] = static_cast<std::uint8_t>(i * 3);
  core.on_setup(setup(0x41, 2, 0, 0, 100).data());
  core.on_out(0, payload.data(), 64);
  EXPECT_TRUE(fn.control_data.empty());
  EXPECT_TRUE(usb.in[0].empty());
  core.on_out(0, payload.data() + 64, 36);
  ASSERT_EQ(fn.control_data.size(), 1u);
  EXPECT_EQ(fn.control_data[0].second, payload);
  EXPECT_EQ(take_in0(), Bytes{});
  EXPECT_EQ(packets, (std::vector<std::size_t>{0}));
  // A data stage the host cuts short is a request error; one longer than the core's buffer too.
  std::size_t stalls = usb.stalls.size();
  core.on_setup(setup(0x41, 2, 0, 0, 100).data());
  core.on_out(0, payload.data(), 10);
  EXPECT_TRUE(ep0_stalled_since(stalls));
  EXPECT_EQ(fn.control_data.size(), 1u);
  stalls = usb.stalls.size();
  core.on_setup(setup(0x41, 2, 0, 0, drivers::UsbDeviceCore::kControlBuffer + 1).data());
  EXPECT_TRUE(ep0_stalled_since(stalls));
  // What the function does not know stalls.
  stalls = usb.stalls.size();
  core.on_setup(setup(0x21, 0x20, 0, 0, 7).data());
  EXPECT_TRUE(ep0_stalled_since(stalls));
}

TEST_F(UsbDeviceCoreTest, DataEndpointsVbusAndSuspendReachTheFunction) {
  ASSERT_TRUE(control_write(0x00, 9, 1));
  const std::uint8_t data[5] = {1, 2, 3, 4, 5};
  core.on_out(2, data, 5);
  ASSERT_EQ(fn.data_out.size(), 1u);
  EXPECT_EQ(fn.data_out[0].second, Bytes(data, data + 5));
  core.on_in_done(3);
  EXPECT_EQ(fn.in_done, (std::vector<std::uint8_t>{3}));

  core.on_suspend();
  EXPECT_TRUE(core.suspended());
  core.on_resume();
  EXPECT_FALSE(core.suspended());
  EXPECT_EQ(fn.suspends, (std::vector<bool>{true, false}));

  EXPECT_FALSE(usb.pull_up);
  core.set_vbus(true);
  EXPECT_TRUE(usb.pull_up);
  core.set_vbus(false);  // unplugged: pull-up off, deconfigured
  EXPECT_FALSE(usb.pull_up);
  EXPECT_FALSE(core.configured());
  EXPECT_EQ(fn.configured.back(), false);
}

}  // namespace
}  // namespace magtrack::fw
