// The board's link polling (USB + UART), which the application's console task and the main loop call:
// glue rather than portable logic. The tasks themselves are in app/application.hpp.
#pragma once

#include "app/application.hpp"
#include "board/stm32f405/otg_fs_device.hpp"
#include "board/stm32f405/usart_transport.hpp"
#include "drivers/usb_cdc_acm.hpp"

namespace magtrack::fw::board {

// Moves bytes between the links and their buffers: USB (when it came up) and the UART; and gives the
// USB class the VBUS sense (PA9), which its D+ pull-up follows.
class Links final : public app::LinkPoller {
 public:
  Links(stm32::UsartTransport& uart, stm32::OtgFsDevice& usb, drivers::UsbCdcAcm& cdc, bool usb_up,
        hw::GpioPort& control, hw::PinMask vbus_sense)
      : uart_(uart), usb_(usb), cdc_(cdc), usb_up_(usb_up), control_(control), vbus_sense_(vbus_sense) {}
  void poll() override {
    uart_.poll();
    if (!usb_up_) return;
    cdc_.set_vbus((control_.read() & vbus_sense_) != 0);
    usb_.poll();
    cdc_.poll();
  }

 private:
  stm32::UsartTransport& uart_;
  stm32::OtgFsDevice& usb_;
  drivers::UsbCdcAcm& cdc_;
  bool usb_up_;
  hw::GpioPort& control_;
  hw::PinMask vbus_sense_;
};

}  // namespace magtrack::fw::board
