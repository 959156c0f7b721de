// The CDC-ACM class against a fake controller that plays the host: enumeration as Linux does it,
// CDC requests, and data both ways.
#include "drivers/usb_cdc_acm.hpp"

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

class UsbCdcAcmTest : public ::testing::Test {
 protected:
  void SetUp() override { cdc.on_bus_reset(); }

  // Host takes every IN packet of ep (acknowledging each) until the device stops sending.
  Bytes take_in(std::uint8_t ep) {
    Bytes all;
    while (!usb.in[ep].empty()) {
      Bytes p = usb.in[ep].front();
      usb.in[ep].pop_front();
      usb.pending[ep] = false;
      packets.push_back(p.size());
      all.insert(all.end(), p.begin(), p.end());
      cdc.on_in_done(ep);
    }
    return all;
  }
  // A control read: SETUP, IN data stage, OUT status.
  Bytes control_read(std::uint8_t type, std::uint8_t req, std::uint16_t value, std::uint16_t length,
                     std::uint16_t index = 0) {
    const std::uint8_t setup[8] = {type, req, static_cast<std::uint8_t>(value), static_cast<std::uint8_t>(value >> 8),
                                   static_cast<std::uint8_t>(index), static_cast<std::uint8_t>(index >> 8),
                                   static_cast<std::uint8_t>(length), static_cast<std::uint8_t>(length >> 8)};
    packets.clear();
    cdc.on_setup(setup);
    Bytes data = take_in(0);
    cdc.on_out(0, nullptr, 0);  // status stage
    return data;
  }
  // A control write without data stage: SETUP then the device's IN status ZLP.
  bool control_write(std::uint8_t type, std::uint8_t req, std::uint16_t value, std::uint16_t index = 0) {
    const std::uint8_t setup[8] = {type, req, static_cast<std::uint8_t>(value), static_cast<std::uint8_t>(value >> 8),
                                   static_cast<std::uint8_t>(index), static_cast<std::uint8_t>(index >> 8), 0, 0};
    const std::size_t stalls = usb.stalls.size();
    packets.clear();
    cdc.on_setup(setup);
    const Bytes status = take_in(0);
    bool ep0_stalled = false;  // a request error; stalls of other endpoints are a halt's effect
    for (std::size_t i = stalls; i < usb.stalls.size(); ++i) ep0_stalled = ep0_stalled || (usb.stalls[i] & 0x7F) == 0;
    return !ep0_stalled && packets.size() == 1 && status.empty();
  }
  void enumerate() {
    control_read(0x80, 6, 0x0100, 64);
    ASSERT_TRUE(control_write(0x00, 5, 7));
    control_read(0x80, 6, 0x0200, 255);
    ASSERT_TRUE(control_write(0x00, 9, 1));
    ASSERT_TRUE(control_write(0x21, 0x22, 0x0003));  // DTR + RTS: port opened
  }

  FakeController usb;
  drivers::UsbCdcAcm cdc{usb, "MT0001"};
  std::vector<std::size_t> packets;
};

TEST_F(UsbCdcAcmTest, DeviceDescriptorCarriesTheProjectIds) {
  const Bytes d = control_read(0x80, 6, 0x0100, 64);
  ASSERT_EQ(d.size(), 18u);
  EXPECT_EQ(d[1], 1);
  EXPECT_EQ(d[7], 64);
  EXPECT_EQ(d[8] | (d[9] << 8), 0x1209);
  EXPECT_EQ(d[10] | (d[11] << 8), 0x4D54);
  EXPECT_EQ(control_read(0x80, 6, 0x0100, 8).size(), 8u) << "truncated to wLength";
}

TEST_F(UsbCdcAcmTest, ConfigurationDescriptorInSeveralPacketsAndTruncated) {
  const Bytes head = control_read(0x80, 6, 0x0200, 9);
  ASSERT_EQ(head.size(), 9u);
  EXPECT_EQ(head[2] | (head[3] << 8), 67);
  const Bytes all = control_read(0x80, 6, 0x0200, 255);
  ASSERT_EQ(all.size(), 67u);
  EXPECT_EQ(packets, (std::vector<std::size_t>{64, 3}));
  // Walk the descriptors: every length adds up, and the three endpoints are there.
  std::vector<std::uint8_t> endpoints;
  for (std::size_t i = 0; i < all.size(); i += all[i]) {
    ASSERT_GT(all[i], 0);
    if (all[i + 1] == 5) endpoints.push_back(all[i + 2]);
  }
  EXPECT_EQ(endpoints, (std::vector<std::uint8_t>{0x82, 0x01, 0x81}));
}

TEST_F(UsbCdcAcmTest, ExactMultipleOfThePacketShorterThanAskedEndsWithZeroLengthPacket) {
  const Bytes d = control_read(0x80, 6, 0x0200, 64);
  EXPECT_EQ(d.size(), 64u);
  EXPECT_EQ(packets, (std::vector<std::size_t>{64})) << "exactly wLength: no ZLP";
  // String 2 is "magtrack sensor array": 2 + 2 * 21 = 44 bytes, asked 255: no ZLP either.
  const Bytes s = control_read(0x80, 6, 0x0302, 255);
  ASSERT_EQ(s.size(), 44u);
  EXPECT_EQ(packets, (std::vector<std::size_t>{44}));
  std::string text;
  for (std::size_t i = 2; i < s.size(); i += 2) text += static_cast<char>(s[i]);
  EXPECT_EQ(text, "magtrack sensor array");
}

TEST_F(UsbCdcAcmTest, StringsAndLanguage) {
  EXPECT_EQ(control_read(0x80, 6, 0x0300, 255), (Bytes{4, 3, 0x09, 0x04}));
  const Bytes serial = control_read(0x80, 6, 0x0303, 255);
  ASSERT_EQ(serial.size(), 14u);
  EXPECT_EQ(serial[2], 'M');
  EXPECT_EQ(serial[12], '1');
}

TEST_F(UsbCdcAcmTest, UnsupportedRequestsStall) {
  control_read(0x80, 6, 0x0600, 10);  // device qualifier: full-speed only
  EXPECT_EQ(usb.stalls, (std::vector<std::uint8_t>{0x80, 0x00}));
  usb.stalls.clear();
  control_read(0x80, 6, 0x0309, 255);  // no string 9
  EXPECT_FALSE(usb.stalls.empty());
  usb.stalls.clear();
  EXPECT_FALSE(control_write(0x00, 9, 2)) << "no configuration 2";
  EXPECT_FALSE(usb.stalls.empty());
}

TEST_F(UsbCdcAcmTest, EnumerationConfiguresTheEndpoints) {
  enumerate();
  EXPECT_EQ(usb.address, 7);
  EXPECT_TRUE(cdc.configured());
  EXPECT_TRUE(cdc.connected());
  EXPECT_TRUE(usb.armed[1]) << "bulk OUT armed";
  const std::vector<std::uint8_t> want = {0x00, 0x80, 0x01, 0x81, 0x82};
  EXPECT_EQ(usb.opened, want);
  EXPECT_EQ(control_read(0x80, 8, 0, 1), (Bytes{1}));
}

TEST_F(UsbCdcAcmTest, LineCodingRoundTrip) {
  enumerate();
  const std::uint8_t setup[8] = {0x21, 0x20, 0, 0, 0, 0, 7, 0};
  cdc.on_setup(setup);
  const std::uint8_t coding[7] = {0x00, 0x10, 0x0E, 0x00, 0, 0, 8};  // 921600 8N1
  cdc.on_out(0, coding, 7);
  EXPECT_EQ(take_in(0), Bytes{}) << "status ZLP";
  EXPECT_EQ(cdc.baud(), 921600u);
  EXPECT_EQ(control_read(0xA1, 0x21, 0, 7), Bytes(coding, coding + 7));
}

TEST_F(UsbCdcAcmTest, NothingIsAcceptedWhileThePortIsClosed) {
  const std::uint8_t b[3] = {1, 2, 3};
  EXPECT_EQ(cdc.writable(), 0u);
  EXPECT_EQ(cdc.write(b, 3), 0u);
  enumerate();
  ASSERT_TRUE(control_write(0x21, 0x22, 0));  // port closed (DTR off)
  EXPECT_EQ(cdc.write(b, 3), 0u);
  ASSERT_TRUE(control_write(0x21, 0x22, 1));
  EXPECT_EQ(cdc.write(b, 3), 3u);
}

TEST_F(UsbCdcAcmTest, BulkInSplitsIntoPacketsAndEndsFullPacketsWithZeroLength) {
  enumerate();
  Bytes data(128);
  for (std::size_t i = 0; i < data.size(); ++i) data[i] = static_cast<std::uint8_t>(i);
  EXPECT_EQ(cdc.write(data.data(), data.size()), 128u);
  packets.clear();
  EXPECT_EQ(take_in(1), data);
  EXPECT_EQ(packets, (std::vector<std::size_t>{64, 64, 0}));
  const std::uint8_t one = 0xFF;
  cdc.write(&one, 1);
  packets.clear();
  EXPECT_EQ(take_in(1), (Bytes{0xFF}));
  EXPECT_EQ(packets, (std::vector<std::size_t>{1}));
}

TEST_F(UsbCdcAcmTest, BulkOutIsFlowControlled) {
  enumerate();
  std::uint8_t packet[64];
  for (int i = 0; i < 64; ++i) packet[i] = static_cast<std::uint8_t>('a' + i % 26);
  int accepted = 0;
  while (usb.armed[1] && accepted < 20) {
    usb.armed[1] = 0;
    cdc.on_out(1, packet, 64);
    ++accepted;
  }
  EXPECT_EQ(accepted, 8) << "512-byte receive buffer: the 8th packet fills it, OUT stays NAKed";
  std::uint8_t got[100];
  EXPECT_EQ(cdc.read(got, 100), 100u);
  EXPECT_TRUE(usb.armed[1]) << "room again: re-armed";
  EXPECT_EQ(got[0], 'a');
  EXPECT_EQ(got[64], 'a');
}

TEST_F(UsbCdcAcmTest, BusResetDeconfigures) {
  enumerate();
  cdc.on_bus_reset();
  EXPECT_FALSE(cdc.configured());
  EXPECT_EQ(usb.address, 0);
  EXPECT_EQ(cdc.writable(), 0u);
}

// ---- Chapter 9: VBUS and the pull-up, endpoint halt, DTR, suspend

TEST_F(UsbCdcAcmTest, ThePullUpIsOnOnlyWhileVbusIsPresent) {
  EXPECT_FALSE(usb.pull_up) << "on battery nothing drives D+";
  EXPECT_EQ(usb.pull_up_changes, 0u);
  cdc.set_vbus(true);
  EXPECT_TRUE(usb.pull_up);
  cdc.set_vbus(true);
  EXPECT_EQ(usb.pull_up_changes, 1u) << "set once, not at every poll";
  enumerate();
  const std::uint8_t b[3] = {1, 2, 3};
  usb.pending[1] = true;  // the host has not taken the previous packet
  ASSERT_EQ(cdc.write(b, 3), 3u);
  cdc.set_vbus(false);  // unplugged
  EXPECT_FALSE(usb.pull_up);
  EXPECT_FALSE(cdc.configured());
  EXPECT_FALSE(cdc.connected());
  EXPECT_EQ(cdc.write(b, 3), 0u);
  cdc.set_vbus(true);  // plugged in again: enumerated afresh, nothing old is sent
  EXPECT_TRUE(usb.pull_up);
  usb.pending[1] = false;
  enumerate();
  usb.in[1].clear();
  cdc.poll();
  EXPECT_TRUE(usb.in[1].empty()) << "the bytes queued before the unplug were dropped";
}

TEST_F(UsbCdcAcmTest, EndpointHaltIsSetReportedAndClearedWithTheDataToggle) {
  enumerate();
  const auto status = [&](std::uint8_t ep) { return control_read(0x82, 0, 0, 2, ep); };
  EXPECT_EQ(status(0x81), (Bytes{0, 0}));
  ASSERT_TRUE(control_write(0x02, 3, 0, 0x81));  // SET_FEATURE(ENDPOINT_HALT) on bulk IN
  EXPECT_EQ(usb.stalls, (std::vector<std::uint8_t>{0x81}));
  EXPECT_EQ(status(0x81), (Bytes{1, 0}));
  EXPECT_EQ(status(0x01), (Bytes{0, 0})) << "the other endpoints are not halted";
  EXPECT_TRUE(cdc.halted(0x81));
  const std::uint8_t b[2] = {7, 8};
  ASSERT_EQ(cdc.write(b, 2), 2u);
  EXPECT_TRUE(usb.in[1].empty()) << "nothing is sent on a halted endpoint";
  ASSERT_TRUE(control_write(0x02, 1, 0, 0x81));  // CLEAR_FEATURE(ENDPOINT_HALT)
  EXPECT_EQ(usb.cleared, (std::vector<std::uint8_t>{0x81})) << "stall cleared, toggle reset to DATA0";
  EXPECT_EQ(status(0x81), (Bytes{0, 0}));
  EXPECT_EQ(take_in(1), (Bytes{7, 8})) << "sending resumes";
}

TEST_F(UsbCdcAcmTest, AHaltedBulkOutIsNotArmedUntilCleared) {
  enumerate();
  ASSERT_TRUE(control_write(0x02, 3, 0, 0x01));
  EXPECT_EQ(usb.stalls, (std::vector<std::uint8_t>{0x01}));
  EXPECT_EQ(control_read(0x82, 0, 0, 2, 0x01), (Bytes{1, 0}));
  usb.armed[1] = 0;
  std::uint8_t got[8];
  EXPECT_EQ(cdc.read(got, 8), 0u);
  EXPECT_FALSE(usb.armed[1]);
  ASSERT_TRUE(control_write(0x02, 1, 0, 0x01));
  EXPECT_TRUE(usb.armed[1]) << "ready for the host's next packet";
  // CLEAR_FEATURE on an endpoint that is not halted still resets its toggle.
  ASSERT_TRUE(control_write(0x02, 1, 0, 0x82));
  EXPECT_EQ(usb.cleared, (std::vector<std::uint8_t>{0x01, 0x82}));
}

TEST_F(UsbCdcAcmTest, HaltRequestsOnEndpointsThatDoNotExistAreRequestErrors) {
  EXPECT_FALSE(control_write(0x02, 3, 0, 0x81)) << "not configured yet: only EP0 exists";
  enumerate();
  usb.stalls.clear();
  EXPECT_FALSE(control_write(0x02, 3, 0, 0x83));
  EXPECT_EQ(usb.stalls, (std::vector<std::uint8_t>{0x80, 0x00}));
  usb.stalls.clear();
  control_read(0x82, 0, 0, 2, 0x03);
  EXPECT_EQ(usb.stalls, (std::vector<std::uint8_t>{0x80, 0x00}));
  usb.stalls.clear();
  EXPECT_FALSE(control_write(0x02, 3, 1, 0x81)) << "feature 1 is no endpoint feature";
  EXPECT_TRUE(control_write(0x02, 3, 0, 0x80)) << "EP0's halt: accepted, no effect (9.4.5)";
  EXPECT_EQ(control_read(0x82, 0, 0, 2, 0x80), (Bytes{0, 0}));
}

TEST_F(UsbCdcAcmTest, SetConfigurationClearsHalts) {
  enumerate();
  ASSERT_TRUE(control_write(0x02, 3, 0, 0x81));
  ASSERT_TRUE(control_write(0x00, 9, 1));
  EXPECT_FALSE(cdc.halted(0x81));
}

TEST_F(UsbCdcAcmTest, DroppingDtrFlushesWhatWasQueued) {
  enumerate();
  Bytes old(1000, 0xAA);
  usb.pending[1] = true;  // the host stopped reading: everything stays queued
  ASSERT_EQ(cdc.write(old.data(), old.size()), old.size());
  ASSERT_TRUE(control_write(0x21, 0x22, 0));  // port closed
  ASSERT_TRUE(control_write(0x21, 0x22, 3));  // and opened again
  usb.pending[1] = false;
  usb.in[1].clear();
  const std::uint8_t fresh[2] = {1, 2};
  ASSERT_EQ(cdc.write(fresh, 2), 2u);
  EXPECT_EQ(take_in(1), (Bytes{1, 2})) << "no stale bytes for the new reader";
}

TEST_F(UsbCdcAcmTest, SuspendStopsAndDropsOutputUntilResume) {
  enumerate();
  const std::uint8_t b[3] = {1, 2, 3};
  usb.pending[1] = true;
  ASSERT_EQ(cdc.write(b, 3), 3u);
  cdc.on_suspend();
  EXPECT_TRUE(cdc.suspended());
  EXPECT_FALSE(cdc.connected());
  EXPECT_EQ(cdc.writable(), 0u);
  EXPECT_EQ(cdc.write(b, 3), 0u);
  usb.pending[1] = false;
  usb.in[1].clear();
  cdc.on_in_done(1);
  EXPECT_TRUE(usb.in[1].empty()) << "nothing sent while suspended";
  cdc.on_resume();
  EXPECT_TRUE(cdc.connected()) << "still configured, port still open";
  ASSERT_EQ(cdc.write(b + 2, 1), 1u);
  EXPECT_EQ(take_in(1), (Bytes{3})) << "what was queued before the suspend was dropped";
  cdc.on_suspend();
  cdc.on_bus_reset();
  EXPECT_FALSE(cdc.suspended()) << "a reset ends a suspend";
}

}  // namespace
}  // namespace magtrack::fw
