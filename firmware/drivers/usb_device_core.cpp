#include "drivers/usb_device_core.hpp"

namespace magtrack::fw::drivers {
namespace {

constexpr std::uint8_t lo(std::uint16_t v) { return static_cast<std::uint8_t>(v & 0xFFu); }
constexpr std::uint8_t hi(std::uint16_t v) { return static_cast<std::uint8_t>(v >> 8); }

constexpr std::uint8_t kLanguages[4] = {4, 3, 0x09, 0x04};  // English (US)

// Standard requests (USB 2.0 table 9-4) and the one feature selector a device must know for endpoints.
constexpr std::uint8_t kGetStatus = 0, kClearFeature = 1, kSetFeature = 3, kSetAddress = 5, kGetDescriptor = 6,
                       kGetConfiguration = 8, kSetConfiguration = 9, kGetInterface = 10, kSetInterface = 11;
constexpr std::uint16_t kEndpointHalt = 0;
constexpr std::uint8_t kTypeMask = 0x60, kTypeStandard = 0x00;

constexpr std::uint8_t halt_bit(std::uint8_t ep_addr) {
  return static_cast<std::uint8_t>(1u << ((ep_addr & 0x3u) + ((ep_addr & 0x80u) != 0 ? 4u : 0u)));
}

UsbSetup decode(const std::uint8_t* s) {
  return {s[0], s[1], static_cast<std::uint16_t>(s[2] | (s[3] << 8)), static_cast<std::uint16_t>(s[4] | (s[5] << 8)),
          static_cast<std::uint16_t>(s[6] | (s[7] << 8))};
}

}  // namespace

bool UsbDeviceCore::halted(std::uint8_t ep_addr) const { return (halted_ & halt_bit(ep_addr)) != 0; }

void UsbDeviceCore::set_vbus(bool present) {
  if (present == vbus_) return;
  vbus_ = present;
  if (!present) deconfigure();  // unplugged: the host is gone
  usb_.set_pull_up(present);
}

void UsbDeviceCore::deconfigure() {
  configuration_ = 0;
  suspended_ = false;
  halted_ = 0;
  function_.on_configured(false);
}

void UsbDeviceCore::on_suspend() {
  suspended_ = true;
  function_.on_suspend(true);
}

void UsbDeviceCore::on_resume() {
  suspended_ = false;
  function_.on_suspend(false);
}

void UsbDeviceCore::on_bus_reset() {
  deconfigure();
  ctrl_in_active_ = false;
  out_expected_ = 0;
  usb_.set_address(0);
  usb_.open_endpoint(0x00, hw::UsbEpType::kControl, kEp0Packet);
  usb_.open_endpoint(0x80, hw::UsbEpType::kControl, kEp0Packet);
  usb_.arm_out(0);
}

// ---- control transfers ---------------------------------------------------------------------------

void UsbDeviceCore::control_stall() {
  ctrl_in_active_ = false;
  out_expected_ = 0;
  usb_.stall(0x80);
  usb_.stall(0x00);
}

void UsbDeviceCore::reply(const std::uint8_t* data, std::size_t n, std::uint16_t w_length) {
  if (n > w_length) n = w_length;
  ctrl_ptr_ = data;
  ctrl_left_ = n;
  // A data stage shorter than requested that ends on a full packet needs a closing zero-length packet.
  ctrl_zlp_ = n < w_length && n % kEp0Packet == 0;
  ctrl_in_active_ = true;
  control_in_next();
}

void UsbDeviceCore::control_in_next() {
  if (ctrl_left_ == 0 && !ctrl_zlp_) {
    ctrl_in_active_ = false;  // data stage done: the host's OUT status packet follows
    usb_.arm_out(0);
    return;
  }
  const std::size_t n = ctrl_left_ < kEp0Packet ? ctrl_left_ : kEp0Packet;
  if (n == 0) ctrl_zlp_ = false;
  usb_.write_packet(0, ctrl_ptr_, n);
  ctrl_ptr_ += n;
  ctrl_left_ -= n;
}

bool UsbDeviceCore::receive(const UsbSetup& setup) {
  if (setup.length == 0 || setup.length > kControlBuffer) return false;
  out_setup_ = setup;
  out_expected_ = setup.length;
  out_received_ = 0;
  usb_.arm_out(0);
  return true;
}

void UsbDeviceCore::on_setup(const std::uint8_t* raw) {
  const UsbSetup s = decode(raw);
  ctrl_in_active_ = false;  // a SETUP ends whatever transfer was in progress
  out_expected_ = 0;
  const bool handled = (s.request_type & kTypeMask) == kTypeStandard ? standard_request(s)
                                                                     : function_.on_class_request(*this, s);
  if (!handled) control_stall();
}

void UsbDeviceCore::on_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) {
  if (ep != 0) {
    function_.on_data_out(ep, data, n);
    return;
  }
  if (out_expected_ != 0) {
    for (std::size_t i = 0; i < n && out_received_ < out_expected_; ++i) ctrl_buf_[out_received_++] = data[i];
    // A short packet ends the stage too (the host sent less than wLength: a request error).
    if (out_received_ < out_expected_ && n == kEp0Packet) {
      usb_.arm_out(0);
      return;
    }
    const bool complete = out_received_ == out_expected_;
    out_expected_ = 0;
    if (!complete) return control_stall();
    function_.on_control_data(out_setup_, ctrl_buf_, out_received_);
    acknowledge();
  }
  usb_.arm_out(0);  // status stage of an IN transfer, or ready for the next SETUP
}

void UsbDeviceCore::on_in_done(std::uint8_t ep) {
  if (ep != 0) {
    function_.on_data_in_done(ep);
    return;
  }
  if (ctrl_in_active_) control_in_next();
}

// ---- standard requests ---------------------------------------------------------------------------

bool UsbDeviceCore::string_descriptor(std::uint8_t index, std::uint16_t w_length) {
  if (index == 0) {
    reply(kLanguages, sizeof kLanguages, w_length);
    return true;
  }
  const UsbDescriptors& d = function_.descriptors();
  if (index > d.string_count) return false;
  std::size_t len = 2;
  for (const char* text = d.strings[index - 1]; *text != '\0' && len + 2 <= sizeof ctrl_buf_ && len + 2 <= 255;
       ++text, len += 2) {
    ctrl_buf_[len] = static_cast<std::uint8_t>(*text);  // ASCII -> UTF-16LE
    ctrl_buf_[len + 1] = 0;
  }
  ctrl_buf_[0] = static_cast<std::uint8_t>(len);
  ctrl_buf_[1] = 3;
  reply(ctrl_buf_, len, w_length);
  return true;
}

bool UsbDeviceCore::get_descriptor(const UsbSetup& s) {
  const std::uint8_t type = hi(s.value), index = lo(s.value);
  const UsbDescriptors& d = function_.descriptors();
  if (type == 1) {
    reply(d.device, 18, s.length);
    return true;
  }
  if (type == 2 && index == 0) {
    reply(d.configuration, d.configuration_size, s.length);
    return true;
  }
  if (type == 3) return string_descriptor(index, s.length);
  return false;  // device qualifier (6) etc.: a full-speed-only device stalls
}

// EP0 always; the function's endpoints once configured (USB 2.0 9.4: other endpoints are a request
// error in the Address state).
bool UsbDeviceCore::endpoint_exists(std::uint8_t ep_addr) const {
  if ((ep_addr & 0x7Fu) == 0) return true;
  return configured() && function_.has_endpoint(ep_addr);
}

bool UsbDeviceCore::set_halt(std::uint8_t ep_addr, bool halt) {
  if (!endpoint_exists(ep_addr)) return false;
  if ((ep_addr & 0x7Fu) == 0) return true;  // the default pipe's halt need not be implemented (9.4.5): accepted, no effect
  if (halt) {
    halted_ = static_cast<std::uint8_t>(halted_ | halt_bit(ep_addr));
    usb_.stall(ep_addr);  // a queued IN packet is dropped with it
  } else {
    halted_ = static_cast<std::uint8_t>(halted_ & ~halt_bit(ep_addr));
    usb_.clear_stall(ep_addr);  // also resets the data toggle, halted or not
  }
  function_.on_halt(ep_addr, halt);
  return true;
}

bool UsbDeviceCore::standard_request(const UsbSetup& s) {
  static constexpr std::uint8_t kZero[2] = {0, 0};
  switch (s.request_type) {
    case 0x80:  // device to host, device
      if (s.request == kGetDescriptor) return get_descriptor(s);
      if (s.request == kGetConfiguration) return reply(&configuration_, 1, s.length), true;
      if (s.request == kGetStatus) return reply(kZero, 2, s.length), true;  // bus powered, no remote wakeup
      return false;
    case 0x81:  // interface
      if (s.request == kGetStatus) return reply(kZero, 2, s.length), true;
      if (s.request == kGetInterface) return reply(kZero, 1, s.length), true;
      return false;
    case 0x82:  // endpoint: GET_STATUS says whether it is halted
      if (s.request != kGetStatus || !endpoint_exists(lo(s.index))) return false;
      ctrl_buf_[0] = halted(lo(s.index)) ? 1 : 0;
      ctrl_buf_[1] = 0;
      return reply(ctrl_buf_, 2, s.length), true;
    case 0x02:  // host to device, endpoint: the halt feature
      if ((s.request != kSetFeature && s.request != kClearFeature) || s.value != kEndpointHalt ||
          !set_halt(lo(s.index), s.request == kSetFeature))
        return false;
      return acknowledge(), true;
    case 0x00:  // host to device, device
      if (s.request == kSetAddress) {
        usb_.set_address(static_cast<std::uint8_t>(s.value & 0x7Fu));
        return acknowledge(), true;
      }
      if (s.request == kSetConfiguration && s.value <= 1) {
        configuration_ = static_cast<std::uint8_t>(s.value);
        halted_ = 0;  // (re)opening the endpoints clears their halt and data toggle
        function_.on_configured(s.value != 0);
        return acknowledge(), true;
      }
      return false;
    case 0x01:  // interface
      if (s.request == kSetInterface && s.value == 0) return acknowledge(), true;
      return false;
    default:
      return false;
  }
}

}  // namespace magtrack::fw::drivers
