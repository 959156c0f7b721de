// The host side of the firmware's USB device, without a kernel or hardware: a full-speed host controller
// port (packets, handshakes, stalls) plus what Linux's hub driver and usbfs do above it (enumeration,
// URBs). It drives any hw::UsbDeviceEvents (the firmware's USB class, drivers/usb_cdc_acm) through the
// hw::UsbDeviceController interface it implements, so the firmware's real descriptors, control requests
// and bulk endpoints answer what libusb sends. sim/host/usb_sim_main.cpp puts it behind umockdev's usbdevfs
// emulation, where libmagtrack's libusb transport talks to it.
//
// Model and limits:
// - One device on one port, full speed, 64-byte packets. Packets move only when the host side asks
//   (take_in / give_out): an IN endpoint holds one queued packet until the host takes it (NAK before),
//   an OUT endpoint accepts one packet per arm_out().
// - A control transfer runs to its end in one call: SETUP, the data stage packet by packet, the status
//   stage. The device answers within the call (the firmware's class does, from its event handlers); a
//   stage it does not answer ends the transfer with -ETIMEDOUT, a stall with -EPIPE (as usbfs reports).
// - URBs follow usbfs: a bulk IN URB completes on a short packet or when full, a bulk OUT URB when all
//   its bytes were accepted; DISCARDURB completes with -ENOENT; after unplug() every pending URB
//   completes with -ENODEV and new ones are refused with ENODEV. Isochronous and interrupt URBs are
//   refused (the firmware's notification endpoint is never used).
#pragma once

#include <cstddef>
#include <cstdint>
#include <deque>
#include <optional>
#include <string>
#include <vector>

#include "hw/usb_device.hpp"

namespace magtrack::fw::sim {

class UsbHostPort final : public hw::UsbDeviceController {
 public:
  static constexpr std::size_t kMaxPacket = 64;

  explicit UsbHostPort(hw::UsbDeviceEvents& device) : device_(device) {}

  // hw::UsbDeviceController: what the device does to its side of the port.
  void set_address(std::uint8_t address) override { address_ = address; }
  void open_endpoint(std::uint8_t ep_addr, hw::UsbEpType type, std::uint16_t max_packet) override;
  bool write_packet(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override;
  void arm_out(std::uint8_t ep) override { endpoint(ep).out_armed = true; }
  void stall(std::uint8_t ep_addr) override;
  void clear_stall(std::uint8_t ep_addr) override;
  void set_pull_up(bool on) override { pull_up_ = on; }

  bool attached() const { return pull_up_; }
  std::uint8_t address() const { return address_; }

  // Bus reset, then Linux's enumeration: the device descriptor, SET_ADDRESS(address), the
  // configuration descriptor (header, then whole), SET_CONFIGURATION(1). Fills `descriptors` with the
  // device descriptor followed by the configuration descriptor, as sysfs's "descriptors" file holds
  // them. False with the reason when the device is not attached or fails a step.
  bool enumerate(std::uint8_t address, std::vector<std::uint8_t>& descriptors, std::string& why);

  // A control transfer: `setup` is the 8-byte SETUP packet, `data` the wLength bytes of the data stage
  // (written for IN, read for OUT). Returns the data-stage byte count, or a negative errno.
  int control(const std::uint8_t* setup, std::uint8_t* data);

  // The host's IN token on endpoint number ep: true with the packet (possibly zero-length) if the
  // device had one queued, false for a NAK.
  bool take_in(std::uint8_t ep, std::uint8_t* out, std::size_t& n);
  // The host's OUT packet (n <= 64) on endpoint number ep: true if the device had armed it, false for
  // a NAK (nothing delivered).
  bool give_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n);
  bool halted(std::uint8_t ep_addr) const;

 private:
  struct Endpoint {
    bool opened = false;
    bool in_full = false;  // an IN packet waits for the host
    std::size_t in_n = 0;
    std::uint8_t in[kMaxPacket] = {};
    bool out_armed = false;
    bool in_stalled = false, out_stalled = false;
  };
  Endpoint& endpoint(std::uint8_t ep) { return endpoints_[ep & 0x0F]; }
  const Endpoint& endpoint(std::uint8_t ep) const { return endpoints_[ep & 0x0F]; }
  int control_read(std::uint8_t* data, std::size_t length);
  int control_write(const std::uint8_t* data, std::size_t length);
  int status_in();

  hw::UsbDeviceEvents& device_;
  Endpoint endpoints_[16];
  std::uint8_t address_ = 0;
  bool pull_up_ = false;
};

// usbfs's URB queue for one opened device, over a UsbHostPort. Completed URBs wait in order to be
// reaped. `tag` identifies an URB to its submitter (the usbdevfs client's URB address).
class UrbQueue {
 public:
  enum class Type : std::uint8_t { kIso = 0, kInterrupt = 1, kControl = 2, kBulk = 3 };  // USBDEVFS_URB_TYPE_*
  struct Urb {
    std::uint64_t tag = 0;
    Type type = Type::kBulk;
    std::uint8_t endpoint = 0;       // with the direction bit
    std::vector<std::uint8_t> data;  // control: SETUP + data stage; OUT: the bytes; IN: capacity
    std::size_t actual = 0;          // bytes moved (control: of the data stage)
    int status = 0;                  // 0 or a negative errno, as usbfs puts it in the URB
  };

  explicit UrbQueue(UsbHostPort& port) : port_(port) {}

  // 0, or the errno SUBMITURB fails with (ENODEV after unplug, EINVAL for an unsupported URB).
  int submit(Urb urb);
  // True if the URB was pending (it then completes with -ENOENT); false (EINVAL) if it is not.
  bool discard(std::uint64_t tag);
  // Moves packets between the port and the pending bulk URBs; call after the device ran.
  void pump();
  // The oldest completed URB, if any.
  std::optional<Urb> reap();
  bool reapable() const { return !completed_.empty(); }
  // The device is gone: every pending URB completes with -ENODEV, new ones are refused.
  void unplug();
  bool unplugged() const { return unplugged_; }
  std::size_t pending() const { return pending_.size(); }

 private:
  bool pump_in(Urb& urb);   // true when the URB is complete
  bool pump_out(Urb& urb);  // true when the URB is complete

  UsbHostPort& port_;
  std::deque<Urb> pending_;  // bulk URBs, in submission order
  std::deque<Urb> completed_;
  bool unplugged_ = false;
};

}  // namespace magtrack::fw::sim
