// The board's tasks that are glue rather than portable logic: buttons, links (USB + UART polling),
// console, sensors, and the misc task (power and calibration handling, LED).
#pragma once

#include <cstdint>

#include "app/buttons.hpp"
#include "app/console.hpp"
#include "app/sampler.hpp"
#include "app/scheduler.hpp"
#include "board/stm32f405/otg_fs_device.hpp"
#include "board/stm32f405/pinout.hpp"
#include "board/stm32f405/stm32_gpio_port.hpp"
#include "board/stm32f405/usart_transport.hpp"
#include "drivers/usb_cdc_acm.hpp"

namespace magtrack::fw::board {

class ButtonsTask final : public app::Task {
 public:
  explicit ButtonsTask(app::Buttons& b) : buttons_(b) {}
  void run(std::uint32_t) override { buttons_.sample(); }

 private:
  app::Buttons& buttons_;
};

// Moves bytes between the links and their buffers: USB (when it came up) and the UART.
class Links {
 public:
  Links(stm32::UsartTransport& uart, stm32::OtgFsDevice& usb, drivers::UsbCdcAcm& cdc, bool usb_up)
      : uart_(uart), usb_(usb), cdc_(cdc), usb_up_(usb_up) {}
  void poll() {
    uart_.poll();
    if (!usb_up_) return;
    usb_.poll();
    cdc_.poll();
  }

 private:
  stm32::UsartTransport& uart_;
  stm32::OtgFsDevice& usb_;
  drivers::UsbCdcAcm& cdc_;
  bool usb_up_;
};

class ConsoleTask final : public app::Task {
 public:
  ConsoleTask(Links& links, app::Console& console) : links_(links), console_(console) {}
  void run(std::uint32_t now) override {
    links_.poll();
    console_.poll(now);
    links_.poll();
  }

 private:
  Links& links_;
  app::Console& console_;
};

using SensorTask = app::SamplerTask;

// Power and calibration (paper Sections 6 and 8), once a second. Started from the power button (no
// USB), the battery hold was closed at boot; once USB power is present the battery is released. In
// calibration mode (P0 held at power-up) the recording runs on battery with the LED flashing; P0
// ends it early; 30 s after it ends the board switches itself off unless USB power has arrived.
class MiscTask final : public app::Task {
 public:
  static constexpr std::uint32_t kGraceSeconds = 30;
  MiscTask(stm32::Stm32GpioPort& control, app::Buttons& buttons, app::Sampler& sampler, app::Console& console,
           bool calibration)
      : control_(control), buttons_(buttons), sampler_(sampler), console_(console), calibration_(calibration) {}
  void run(std::uint32_t now) override {
    const bool usb = (control_.read() & kVbusSense) != 0;
    if (usb) control_.set_reset(0, kBatteryHold);
    const bool p0 = (buttons_.take_presses() & kButtonP0) != 0;
    if (calibration_ && sampler_.recording() && p0) console_.stop_streaming(now);
    if (calibration_ && !sampler_.recording()) {
      if (++idle_seconds_ >= kGraceSeconds && !usb) control_.set_reset(0, kBatteryHold);  // off
    }
    led_ = !led_;
    control_.set_reset(led_ ? kLed : 0, led_ ? 0 : kLed);
  }

 private:
  stm32::Stm32GpioPort& control_;
  app::Buttons& buttons_;
  app::Sampler& sampler_;
  app::Console& console_;
  bool calibration_;
  std::uint32_t idle_seconds_ = 0;
  bool led_ = false;
};

}  // namespace magtrack::fw::board
