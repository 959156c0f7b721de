// USB device: the narrow interface between a device class (drivers/usb_cdc_acm) and the controller
// backend (the STM32 OTG FS core on the target, a fake in host tests). The backend owns the hardware
// and the packet memory; it calls the UsbDeviceEvents of the class from its poll/IRQ routine.
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::fw::hw {

enum class UsbEpType : std::uint8_t { kControl = 0, kIsochronous = 1, kBulk = 2, kInterrupt = 3 };

class UsbDeviceController {
 public:
  virtual ~UsbDeviceController() = default;
  // Called while handling SET_ADDRESS (setup stage); the backend applies it when its hardware wants
  // (the STM32 OTG core: at once; others: after the status stage).
  virtual void set_address(std::uint8_t address) = 0;
  virtual void open_endpoint(std::uint8_t ep_addr, UsbEpType type, std::uint16_t max_packet) = 0;
  // Queues one IN packet of n <= max packet bytes (0 = zero-length packet) on endpoint number ep.
  // False when the previous packet of that endpoint has not been taken by the host yet.
  virtual bool write_packet(std::uint8_t ep, const std::uint8_t* data, std::size_t n) = 0;
  // OUT endpoints NAK until armed; arming accepts one packet.
  virtual void arm_out(std::uint8_t ep) = 0;
  // Stalls ep_addr (0x80 | n for IN); a control endpoint's stall clears with the next SETUP. A stalled
  // IN endpoint drops the packet it had queued.
  virtual void stall(std::uint8_t ep_addr) = 0;
  // Ends a non-control endpoint's stall (CLEAR_FEATURE(ENDPOINT_HALT)) and resets its data toggle to
  // DATA0, as USB 2.0 9.4.5 requires.
  virtual void clear_stall(std::uint8_t ep_addr) = 0;
  // The D+ pull-up that tells the host a full-speed device is attached (soft connect / disconnect).
  virtual void set_pull_up(bool on) = 0;

 protected:
  UsbDeviceController() = default;
  UsbDeviceController(const UsbDeviceController&) = default;
  UsbDeviceController& operator=(const UsbDeviceController&) = default;
};

class UsbDeviceEvents {
 public:
  virtual ~UsbDeviceEvents() = default;
  virtual void on_bus_reset() = 0;
  virtual void on_setup(const std::uint8_t* setup) = 0;  // the 8 bytes of a SETUP packet
  virtual void on_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) = 0;
  virtual void on_in_done(std::uint8_t ep) = 0;  // the host took the last IN packet of ep
  virtual void on_suspend() = 0;                 // the bus has been idle for 3 ms (USB 2.0 7.1.7.6)
  virtual void on_resume() = 0;                  // bus activity again after a suspend

 protected:
  UsbDeviceEvents() = default;
  UsbDeviceEvents(const UsbDeviceEvents&) = default;
  UsbDeviceEvents& operator=(const UsbDeviceEvents&) = default;
};

}  // namespace magtrack::fw::hw
