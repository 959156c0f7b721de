// Test double: a USB device controller whose far side the test plays as the host. IN packets queue per
// endpoint until the test takes them (one in flight per endpoint, as the hardware's single buffer);
// OUT endpoints count how often they were armed; a stalled IN endpoint drops its queued packet.
#pragma once

#include <cstdint>
#include <deque>
#include <vector>

#include "hw/usb_device.hpp"

namespace magtrack::fw::testing {

using Bytes = std::vector<std::uint8_t>;

class FakeUsbController final : public hw::UsbDeviceController {
 public:
  void set_address(std::uint8_t a) override { address = a; }
  void open_endpoint(std::uint8_t ep, hw::UsbEpType, std::uint16_t) override { opened.push_back(ep); }
  bool write_packet(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override {
    if (pending[ep]) return false;
    pending[ep] = true;
    in[ep].push_back(Bytes(data, data + n));
    return true;
  }
  void arm_out(std::uint8_t ep) override { ++armed[ep & 0x7F]; }
  void stall(std::uint8_t ep) override {
    stalls.push_back(ep);
    const std::uint8_t n = ep & 0x7F;
    if ((ep & 0x80) != 0 && n != 0 && pending[n]) {  // a stalled bulk/interrupt IN drops its queued packet
      in[n].pop_back();
      pending[n] = false;
    }
  }
  void clear_stall(std::uint8_t ep) override { cleared.push_back(ep); }
  void set_pull_up(bool on) override {
    pull_up = on;
    ++pull_up_changes;
  }

  std::uint8_t address = 0xFF;
  bool pull_up = false;
  unsigned pull_up_changes = 0;
  std::vector<std::uint8_t> opened, stalls, cleared;
  bool pending[4] = {};
  unsigned armed[4] = {};  // times each OUT endpoint was armed (set to 0 to watch for the next)
  std::deque<Bytes> in[4];
};

}  // namespace magtrack::fw::testing
