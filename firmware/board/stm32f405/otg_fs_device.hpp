// hw::UsbDeviceController on the STM32F405 USB OTG FS core (device mode, internal full-speed PHY on
// PA11/PA12), polled from the main loop (no interrupts). Needs the 48 MHz clock from the HSE-based
// PLL: the HSI is not accurate enough for USB.
//
// FIFO RAM (320 words): RX 128 words, EP0 IN 32, EP1 IN (bulk) 128, EP2 IN (interrupt) 16.
// SETUP packets are taken from the RX FIFO and handed to the class at "SETUP stage done"; EP0 OUT is
// re-armed for the next SETUP after each one. Every wait on the core is bounded.
//
// Written from RM0090 (section 34); not yet run on hardware (QEMU does not emulate the OTG core).
#pragma once

#include <cstddef>
#include <cstdint>

#include "hw/usb_device.hpp"

namespace magtrack::fw::stm32 {

class OtgFsDevice final : public hw::UsbDeviceController {
 public:
  static constexpr unsigned kEndpoints = 4;

  // Clocks, pins, core reset, device mode, FIFOs; the DP pull-up stays off (soft disconnect) until
  // set_pull_up(true): the class connects only while VBUS is present. False when the core did not come
  // out of reset (e.g. not emulated).
  bool init();
  void attach(hw::UsbDeviceEvents& events) { events_ = &events; }
  // Handles every pending core event; call often (at least every millisecond or two).
  void poll();

  void set_address(std::uint8_t address) override;
  void open_endpoint(std::uint8_t ep_addr, hw::UsbEpType type, std::uint16_t max_packet) override;
  bool write_packet(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override;
  void arm_out(std::uint8_t ep) override;
  void stall(std::uint8_t ep_addr) override;
  void clear_stall(std::uint8_t ep_addr) override;
  void set_pull_up(bool on) override;

 private:
  void bus_reset();
  void read_rx_fifo();
  void arm_setup();
  void flush_tx_fifo(unsigned n);

  hw::UsbDeviceEvents* events_ = nullptr;
  bool ready_ = false;
  std::uint8_t setup_[8] = {};
  std::uint8_t out_buf_[kEndpoints][64] = {};
  std::size_t out_len_[kEndpoints] = {};
  std::uint16_t out_mps_[kEndpoints] = {64, 64, 64, 64};
};

// The 96-bit unique device ID as 24 hex digits (the USB serial number).
const char* unique_id_string();

}  // namespace magtrack::fw::stm32
