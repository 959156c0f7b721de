// USB CDC-ACM ("virtual serial port") device class, full speed, as a ByteTransport: the host sees
// /dev/ttyACM* (VID 0x1209 / PID 0x4D54, packaging/udev/70-magtrack.rules).
//
// Standard and CDC control requests on endpoint 0 (multi-packet IN data stages with a closing
// zero-length packet, OUT data stage for SET_LINE_CODING), a bulk pair for the data (0x01 OUT,
// 0x81 IN, 64 bytes) and the interrupt notification endpoint 0x82 that ACM requires (never used).
// Unsupported requests stall. Output is accepted only while the host has the port open (DTR set) and
// the bus is not suspended, so a closed port drops frames (counted by the sampler) instead of sending
// stale data later; what was queued is dropped when DTR falls or the bus suspends.
//
// Chapter 9 (USB 2.0): the D+ pull-up is on only while VBUS is present (set_vbus: the board also runs
// on battery, and a device must not drive D+ into an unpowered host); SET_FEATURE / CLEAR_FEATURE
// (ENDPOINT_HALT) halt and resume the data endpoints (clearing resets the data toggle) and GET_STATUS
// reports the halt; suspend and resume come from the controller.
#pragma once

#include <cstddef>
#include <cstdint>

#include "util/ring_buffer.hpp"
#include "hw/byte_transport.hpp"
#include "hw/usb_device.hpp"

namespace magtrack::fw::drivers {

class UsbCdcAcm final : public hw::ByteTransport, public hw::UsbDeviceEvents {
 public:
  static constexpr std::uint16_t kVendorId = 0x1209;
  static constexpr std::uint16_t kProductId = 0x4D54;
  static constexpr std::uint8_t kDataOut = 0x01, kDataIn = 0x81, kNotify = 0x82;
  static constexpr std::uint16_t kPacket = 64;

  // serial: ASCII serial-number string (e.g. from the MCU's unique ID); must outlive the object.
  UsbCdcAcm(hw::UsbDeviceController& usb, const char* serial) : usb_(usb), serial_(serial) {}

  // ByteTransport
  std::size_t writable() const override { return connected() ? tx_.free() : 0; }
  std::size_t write(const std::uint8_t* data, std::size_t n) override;
  std::size_t read(std::uint8_t* data, std::size_t n) override;

  // Starts the next bulk IN packet if the endpoint is free: call from the main loop.
  void poll();

  // The board's VBUS sense (call it from the main loop with the pin's level): the pull-up follows it,
  // and losing VBUS is a disconnect (deconfigured, queued output dropped).
  void set_vbus(bool present);
  bool vbus() const { return vbus_; }

  bool configured() const { return configuration_ != 0; }
  bool suspended() const { return suspended_; }
  bool connected() const override { return configured() && dtr_ && !suspended_; }
  bool halted(std::uint8_t ep_addr) const;
  std::uint32_t baud() const;  // what the host set (meaningless for USB, reported for completeness)

  // UsbDeviceEvents
  void on_bus_reset() override;
  void on_setup(const std::uint8_t* setup) override;
  void on_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override;
  void on_in_done(std::uint8_t ep) override;
  void on_suspend() override;
  void on_resume() override;

 private:
  void control_in(const std::uint8_t* data, std::size_t n, std::uint16_t w_length);
  void control_in_next();
  void control_status_in() { usb_.write_packet(0, nullptr, 0); }
  void control_stall();
  bool get_descriptor(std::uint16_t w_value, std::uint16_t w_length);
  void set_configuration(std::uint8_t value);
  void set_control_lines(std::uint16_t w_value);
  bool endpoint_exists(std::uint8_t ep_addr) const;
  // SET_FEATURE / CLEAR_FEATURE(ENDPOINT_HALT) on ep_addr; false: a request error (stall).
  bool set_halt(std::uint8_t ep_addr, bool halt);
  void arm_data_out();
  void deconfigure();

  hw::UsbDeviceController& usb_;
  const char* serial_;
  util::RingBuffer<2048> tx_;
  util::RingBuffer<512> rx_;

  std::uint8_t configuration_ = 0;
  bool dtr_ = false;
  bool vbus_ = false;
  bool suspended_ = false;
  std::uint8_t halted_ = 0;  // bit n: OUT endpoint n, bit 4 + n: IN endpoint n
  std::uint8_t line_coding_[7] = {0x00, 0xC2, 0x01, 0x00, 0, 0, 8};  // 115200 8N1

  // Control transfer state.
  std::uint8_t ctrl_buf_[72] = {};  // string descriptors are built here
  const std::uint8_t* ctrl_ptr_ = nullptr;
  std::size_t ctrl_left_ = 0;
  bool ctrl_zlp_ = false;
  bool ctrl_in_active_ = false;
  bool expect_line_coding_ = false;

  // Bulk state.
  bool in_busy_ = false;
  std::size_t last_in_len_ = 0;
  bool out_waiting_ = false;  // an OUT packet arrived while rx had no room for the next: not re-armed
};

}  // namespace magtrack::fw::drivers
