// USB device core (USB 2.0 Chapter 9), full speed, independent of any device class, as TinyUSB splits
// usbd from its class drivers: it owns endpoint 0 and does the rest of the device's side of the bus.
//
// - Control transfers: SETUP, IN data stages in packets of 64 with a closing zero-length packet when a
//   shorter-than-requested reply ends on a full packet, OUT data stages (several packets) handed to
//   the function once complete, the status stage, and stalls for request errors.
// - Standard requests: GET_DESCRIPTOR (device, configuration, strings from the function's tables; the
//   core turns ASCII into UTF-16LE), SET_ADDRESS, GET/SET_CONFIGURATION, GET_STATUS on the device, an
//   interface or an endpoint (halted or not), SET/CLEAR_FEATURE(ENDPOINT_HALT) (clearing resets the data
//   toggle), GET/SET_INTERFACE (alternate setting 0 only). A request for an endpoint the configuration
//   does not have is a request error.
// - Device state: bus reset and VBUS loss deconfigure, the D+ pull-up follows VBUS (the board also runs
//   on battery: a device must not drive D+ into an unpowered host), suspend and resume.
//
// A class (drivers/usb_cdc_acm) is a UsbFunction: its descriptors and endpoints, its class requests
// (answered through reply/receive/acknowledge), its data endpoints' events.
#pragma once

#include <cstddef>
#include <cstdint>

#include "hw/usb_device.hpp"

namespace magtrack::fw::drivers {

struct UsbSetup {
  std::uint8_t request_type = 0;
  std::uint8_t request = 0;
  std::uint16_t value = 0;
  std::uint16_t index = 0;
  std::uint16_t length = 0;
};

struct UsbDescriptors {
  const std::uint8_t* device = nullptr;  // 18 bytes
  const std::uint8_t* configuration = nullptr;
  std::size_t configuration_size = 0;
  const char* const* strings = nullptr;  // ASCII; string index i + 1 (0 is the language list)
  std::size_t string_count = 0;
};

class UsbDeviceCore;

class UsbFunction {
 public:
  virtual ~UsbFunction() = default;
  virtual const UsbDescriptors& descriptors() const = 0;
  // The non-zero endpoints of the configuration (0x81 style addresses).
  virtual bool has_endpoint(std::uint8_t ep_addr) const = 0;
  // SET_CONFIGURATION(1): open the endpoints; false: deconfigured (SET_CONFIGURATION(0), bus reset,
  // VBUS lost): drop what was in flight.
  virtual void on_configured(bool configured) = 0;
  // A class or vendor request (setup stage): answer with core.reply(), core.receive() or
  // core.acknowledge(); false is a request error (stall).
  virtual bool on_class_request(UsbDeviceCore& core, const UsbSetup& setup) = 0;
  // The OUT data stage of a request accepted with receive(), complete (the core sends the status stage).
  virtual void on_control_data(const UsbSetup& setup, const std::uint8_t* data, std::size_t n) = 0;
  virtual void on_data_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) = 0;
  virtual void on_data_in_done(std::uint8_t ep) = 0;
  // SET/CLEAR_FEATURE(ENDPOINT_HALT) changed ep_addr (the controller's stall is already set/cleared).
  virtual void on_halt(std::uint8_t ep_addr, bool halted) = 0;
  virtual void on_suspend(bool suspended) = 0;

 protected:
  UsbFunction() = default;
  UsbFunction(const UsbFunction&) = default;
  UsbFunction& operator=(const UsbFunction&) = default;
};

class UsbDeviceCore final : public hw::UsbDeviceEvents {
 public:
  static constexpr std::uint16_t kEp0Packet = 64;
  static constexpr std::size_t kControlBuffer = 128;  // string descriptors and OUT data stages

  UsbDeviceCore(hw::UsbDeviceController& usb, UsbFunction& function) : usb_(usb), function_(function) {}

  // The board's VBUS sense (call from the main loop): the pull-up follows it; losing VBUS deconfigures.
  void set_vbus(bool present);
  bool vbus() const { return vbus_; }
  bool configured() const { return configuration_ != 0; }
  bool suspended() const { return suspended_; }
  bool halted(std::uint8_t ep_addr) const;
  hw::UsbDeviceController& controller() { return usb_; }

  // For the function's on_class_request: an IN data stage (at most `setup.length` bytes are sent; data
  // must stay valid until the transfer ends), an OUT data stage of setup.length bytes
  // (<= kControlBuffer; false: too long), or no data stage.
  void reply(const std::uint8_t* data, std::size_t n, std::uint16_t w_length);
  bool receive(const UsbSetup& setup);
  void acknowledge() { usb_.write_packet(0, nullptr, 0); }

  // UsbDeviceEvents
  void on_bus_reset() override;
  void on_setup(const std::uint8_t* setup) override;
  void on_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override;
  void on_in_done(std::uint8_t ep) override;
  void on_suspend() override;
  void on_resume() override;

 private:
  bool standard_request(const UsbSetup& s);
  bool get_descriptor(const UsbSetup& s);
  bool string_descriptor(std::uint8_t index, std::uint16_t w_length);
  bool endpoint_exists(std::uint8_t ep_addr) const;
  bool set_halt(std::uint8_t ep_addr, bool halt);
  void control_in_next();
  void control_stall();
  void deconfigure();

  hw::UsbDeviceController& usb_;
  UsbFunction& function_;
  std::uint8_t configuration_ = 0;
  bool vbus_ = false;
  bool suspended_ = false;
  std::uint8_t halted_ = 0;  // bit n: OUT endpoint n, bit 4 + n: IN endpoint n

  // Control transfer state.
  std::uint8_t ctrl_buf_[kControlBuffer] = {};
  const std::uint8_t* ctrl_ptr_ = nullptr;
  std::size_t ctrl_left_ = 0;
  bool ctrl_zlp_ = false;
  bool ctrl_in_active_ = false;
  UsbSetup out_setup_;
  std::size_t out_expected_ = 0;  // an OUT data stage in progress: its length (0: none)
  std::size_t out_received_ = 0;
};

}  // namespace magtrack::fw::drivers
