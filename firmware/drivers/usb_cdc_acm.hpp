// USB CDC-ACM ("virtual serial port") device class, full speed, as a ByteTransport: the host sees
// /dev/ttyACM* (VID 0x1209 / PID 0x4D54, packaging/udev/70-magtrack.rules).
//
// The class only: Chapter 9 (endpoint 0, standard requests, halts, VBUS and the pull-up, suspend) is
// the device core's (drivers/usb_device_core), which this object owns and forwards the controller's
// events to. Here: the descriptors, the CDC requests (SET/GET_LINE_CODING, SET_CONTROL_LINE_STATE,
// SEND_BREAK), a bulk pair for the data (0x01 OUT, 0x81 IN, 64 bytes) and the interrupt notification
// endpoint 0x82 that ACM requires (never used). Output is accepted only while the host has the port
// open (DTR set) and the bus is not suspended, so a closed port drops frames (counted by the sampler)
// instead of sending stale data later; what was queued is dropped when DTR falls, the bus suspends or
// the device is deconfigured (bus reset, VBUS lost).
#pragma once

#include <cstddef>
#include <cstdint>

#include "util/ring_buffer.hpp"
#include "hw/byte_transport.hpp"
#include "hw/usb_device.hpp"
#include "drivers/usb_device_core.hpp"

namespace magtrack::fw::drivers {

class UsbCdcAcm final : public hw::ByteTransport, public hw::UsbDeviceEvents, private UsbFunction {
 public:
  static constexpr std::uint16_t kVendorId = 0x1209;
  static constexpr std::uint16_t kProductId = 0x4D54;
  static constexpr std::uint8_t kDataOut = 0x01, kDataIn = 0x81, kNotify = 0x82;
  static constexpr std::uint16_t kPacket = 64;

  // serial: ASCII serial-number string (e.g. from the MCU's unique ID); must outlive the object.
  UsbCdcAcm(hw::UsbDeviceController& usb, const char* serial);

  // ByteTransport
  std::size_t writable() const override { return connected() ? tx_.free() : 0; }
  std::size_t write(const std::uint8_t* data, std::size_t n) override;
  std::size_t read(std::uint8_t* data, std::size_t n) override;

  // Starts the next bulk IN packet if the endpoint is free: call from the main loop.
  void poll();

  // The board's VBUS sense (call it from the main loop with the pin's level): see UsbDeviceCore.
  void set_vbus(bool present) { core_.set_vbus(present); }
  bool vbus() const { return core_.vbus(); }

  bool configured() const { return core_.configured(); }
  bool suspended() const { return core_.suspended(); }
  bool connected() const override { return configured() && dtr_ && !suspended(); }
  bool halted(std::uint8_t ep_addr) const { return core_.halted(ep_addr); }
  std::uint32_t baud() const;  // what the host set (meaningless for USB, reported for completeness)

  // UsbDeviceEvents: the core's.
  void on_bus_reset() override { core_.on_bus_reset(); }
  void on_setup(const std::uint8_t* setup) override { core_.on_setup(setup); }
  void on_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override { core_.on_out(ep, data, n); }
  void on_in_done(std::uint8_t ep) override { core_.on_in_done(ep); }
  void on_suspend() override { core_.on_suspend(); }
  void on_resume() override { core_.on_resume(); }

 private:
  // UsbFunction
  const UsbDescriptors& descriptors() const override { return descriptors_; }
  bool has_endpoint(std::uint8_t ep_addr) const override;
  void on_configured(bool configured) override;
  bool on_class_request(UsbDeviceCore& core, const UsbSetup& setup) override;
  void on_control_data(const UsbSetup& setup, const std::uint8_t* data, std::size_t n) override;
  void on_data_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override;
  void on_data_in_done(std::uint8_t ep) override;
  void on_halt(std::uint8_t ep_addr, bool halted) override;
  void on_suspend(bool suspended) override;

  void set_control_lines(std::uint16_t w_value);
  void arm_data_out();

  hw::UsbDeviceController& usb_;
  const char* strings_[3];
  UsbDescriptors descriptors_;
  UsbDeviceCore core_;
  util::RingBuffer<2048> tx_;
  util::RingBuffer<512> rx_;

  bool dtr_ = false;
  std::uint8_t line_coding_[7] = {0x00, 0xC2, 0x01, 0x00, 0, 0, 8};  // 115200 8N1

  // Bulk state.
  bool in_busy_ = false;
  std::size_t last_in_len_ = 0;
  bool out_waiting_ = false;  // an OUT packet arrived while rx had no room for the next: not re-armed
};

}  // namespace magtrack::fw::drivers
