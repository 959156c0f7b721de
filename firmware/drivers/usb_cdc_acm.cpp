#include "drivers/usb_cdc_acm.hpp"

namespace magtrack::fw::drivers {
namespace {

constexpr std::uint8_t lo(std::uint16_t v) { return static_cast<std::uint8_t>(v & 0xFFu); }
constexpr std::uint8_t hi(std::uint16_t v) { return static_cast<std::uint8_t>(v >> 8); }

constexpr std::uint8_t kDeviceDescriptor[18] = {
    18, 1,                                    // bLength, DEVICE
    0x00, 0x02,                               // USB 2.0
    0x02, 0x00, 0x00,                         // class CDC (interfaces say the rest)
    UsbCdcAcm::kPacket,                       // EP0 max packet
    lo(UsbCdcAcm::kVendorId), hi(UsbCdcAcm::kVendorId),
    lo(UsbCdcAcm::kProductId), hi(UsbCdcAcm::kProductId),
    0x00, 0x01,                               // bcdDevice 1.00
    1, 2, 3,                                  // manufacturer, product, serial strings
    1};                                       // one configuration

constexpr std::uint8_t kConfigDescriptor[67] = {
    9, 2, 67, 0, 2, 1, 0, 0x80, 50,           // configuration: 2 interfaces, bus powered, 100 mA
    // Interface 0: communication class, abstract control model.
    9, 4, 0, 0, 1, 0x02, 0x02, 0x01, 0,
    5, 0x24, 0x00, 0x10, 0x01,                // header functional descriptor, CDC 1.10
    5, 0x24, 0x01, 0x00, 0x01,                // call management: data interface 1
    4, 0x24, 0x02, 0x02,                      // ACM: line coding and serial state
    5, 0x24, 0x06, 0x00, 0x01,                // union: master 0, slave 1
    7, 5, UsbCdcAcm::kNotify, 0x03, 8, 0, 255,  // notification endpoint, interrupt, 8 bytes
    // Interface 1: data class.
    9, 4, 1, 0, 2, 0x0A, 0x00, 0x00, 0,
    7, 5, UsbCdcAcm::kDataOut, 0x02, lo(UsbCdcAcm::kPacket), hi(UsbCdcAcm::kPacket), 0,
    7, 5, UsbCdcAcm::kDataIn, 0x02, lo(UsbCdcAcm::kPacket), hi(UsbCdcAcm::kPacket), 0};
static_assert(sizeof kConfigDescriptor == 67);

constexpr std::uint8_t kLanguages[4] = {4, 3, 0x09, 0x04};  // English (US)
constexpr const char* kManufacturer = "magtrack";
constexpr const char* kProduct = "magtrack sensor array";

// Standard and CDC requests.
constexpr std::uint8_t kGetStatus = 0, kClearFeature = 1, kSetFeature = 3, kSetAddress = 5, kGetDescriptor = 6, kGetConfiguration = 8,
                       kSetConfiguration = 9, kGetInterface = 10, kSetInterface = 11;
constexpr std::uint16_t kEndpointHalt = 0;  // feature selector
constexpr std::uint8_t halt_bit(std::uint8_t ep_addr) {
  return static_cast<std::uint8_t>(1u << ((ep_addr & 0x3u) + ((ep_addr & 0x80u) != 0 ? 4u : 0u)));
}
constexpr std::uint8_t kSetLineCoding = 0x20, kGetLineCoding = 0x21, kSetControlLineState = 0x22,
                       kSendBreak = 0x23;

}  // namespace

std::size_t UsbCdcAcm::write(const std::uint8_t* data, std::size_t n) {
  if (!connected()) return 0;
  const std::size_t taken = tx_.push(data, n);
  poll();
  return taken;
}

std::size_t UsbCdcAcm::read(std::uint8_t* data, std::size_t n) {
  const std::size_t got = rx_.pop(data, n);
  if (out_waiting_ && !halted(kDataOut)) arm_data_out();
  return got;
}

// Arms the bulk OUT endpoint when the receive buffer has room for a whole packet, else remembers to.
void UsbCdcAcm::arm_data_out() {
  out_waiting_ = rx_.free() < kPacket;
  if (!out_waiting_) usb_.arm_out(kDataOut);
}

bool UsbCdcAcm::halted(std::uint8_t ep_addr) const { return (halted_ & halt_bit(ep_addr)) != 0; }

void UsbCdcAcm::set_vbus(bool present) {
  if (present == vbus_) return;
  vbus_ = present;
  if (!present) deconfigure();  // unplugged: the host is gone
  usb_.set_pull_up(present);
}

// Back to the default state's view of the data: no configuration, port closed, nothing queued.
void UsbCdcAcm::deconfigure() {
  configuration_ = 0;
  dtr_ = false;
  suspended_ = false;
  halted_ = 0;
  in_busy_ = false;
  last_in_len_ = 0;
  out_waiting_ = false;
  tx_.clear();
}

void UsbCdcAcm::on_suspend() {
  suspended_ = true;
  tx_.clear();  // the host is not reading: what it finds on resume should be new
}

void UsbCdcAcm::on_resume() { suspended_ = false; }

std::uint32_t UsbCdcAcm::baud() const {
  return static_cast<std::uint32_t>(line_coding_[0]) | (static_cast<std::uint32_t>(line_coding_[1]) << 8) |
         (static_cast<std::uint32_t>(line_coding_[2]) << 16) | (static_cast<std::uint32_t>(line_coding_[3]) << 24);
}

void UsbCdcAcm::poll() {
  if (!configured() || in_busy_ || suspended_ || halted(kDataIn)) return;
  std::uint8_t packet[kPacket];
  const std::size_t n = tx_.pop(packet, kPacket);
  if (n == 0 && last_in_len_ != kPacket) return;  // nothing to send, no transfer to terminate
  // n == 0 after a full packet: a zero-length packet ends the transfer so the host's read returns.
  if (usb_.write_packet(kDataIn & 0x7Fu, packet, n)) {
    in_busy_ = true;
    last_in_len_ = n;
  }
}

void UsbCdcAcm::on_bus_reset() {
  deconfigure();
  ctrl_in_active_ = false;
  expect_line_coding_ = false;
  usb_.set_address(0);
  usb_.open_endpoint(0x00, hw::UsbEpType::kControl, kPacket);
  usb_.open_endpoint(0x80, hw::UsbEpType::kControl, kPacket);
  usb_.arm_out(0);
}

void UsbCdcAcm::control_stall() {
  ctrl_in_active_ = false;
  expect_line_coding_ = false;
  usb_.stall(0x80);
  usb_.stall(0x00);
}

void UsbCdcAcm::control_in(const std::uint8_t* data, std::size_t n, std::uint16_t w_length) {
  if (n > w_length) n = w_length;
  ctrl_ptr_ = data;
  ctrl_left_ = n;
  // A data stage shorter than requested that ends on a full packet needs a closing zero-length packet.
  ctrl_zlp_ = n < w_length && n % kPacket == 0;
  ctrl_in_active_ = true;
  control_in_next();
}

void UsbCdcAcm::control_in_next() {
  if (ctrl_left_ == 0 && !ctrl_zlp_) {
    ctrl_in_active_ = false;  // data stage done: the host's OUT status packet follows
    usb_.arm_out(0);
    return;
  }
  const std::size_t n = ctrl_left_ < kPacket ? ctrl_left_ : kPacket;
  if (n == 0) ctrl_zlp_ = false;
  usb_.write_packet(0, ctrl_ptr_, n);
  ctrl_ptr_ += n;
  ctrl_left_ -= n;
}

bool UsbCdcAcm::get_descriptor(std::uint16_t w_value, std::uint16_t w_length) {
  const std::uint8_t type = hi(w_value), index = lo(w_value);
  if (type == 1) {
    control_in(kDeviceDescriptor, sizeof kDeviceDescriptor, w_length);
    return true;
  }
  if (type == 2 && index == 0) {
    control_in(kConfigDescriptor, sizeof kConfigDescriptor, w_length);
    return true;
  }
  if (type != 3) return false;  // device qualifier (6) etc.: a full-speed-only device stalls
  if (index == 0) {
    control_in(kLanguages, sizeof kLanguages, w_length);
    return true;
  }
  const char* text = index == 1 ? kManufacturer : index == 2 ? kProduct : index == 3 ? serial_ : nullptr;
  if (text == nullptr) return false;
  std::size_t len = 2;
  for (; *text != '\0' && len + 2 <= sizeof ctrl_buf_; ++text, len += 2) {
    ctrl_buf_[len] = static_cast<std::uint8_t>(*text);  // ASCII -> UTF-16LE
    ctrl_buf_[len + 1] = 0;
  }
  ctrl_buf_[0] = static_cast<std::uint8_t>(len);
  ctrl_buf_[1] = 3;
  control_in(ctrl_buf_, len, w_length);
  return true;
}

void UsbCdcAcm::set_configuration(std::uint8_t value) {
  configuration_ = value;
  in_busy_ = false;
  last_in_len_ = 0;
  halted_ = 0;  // (re)opening the endpoints clears their halt and data toggle
  if (value == 0) return;
  usb_.open_endpoint(kDataOut, hw::UsbEpType::kBulk, kPacket);
  usb_.open_endpoint(kDataIn, hw::UsbEpType::kBulk, kPacket);
  usb_.open_endpoint(kNotify, hw::UsbEpType::kInterrupt, 8);
  arm_data_out();
}

// DTR is the host's "port open". When it falls, whatever is queued was meant for the reader that
// left: dropped, so the next one that opens the port starts with fresh frames.
void UsbCdcAcm::set_control_lines(std::uint16_t w_value) {
  const bool dtr = (w_value & 0x1u) != 0;
  if (dtr_ && !dtr) tx_.clear();
  dtr_ = dtr;
}

// EP0 always; the data and notification endpoints once configured (USB 2.0 9.4: other endpoints are a
// request error in the Address state).
bool UsbCdcAcm::endpoint_exists(std::uint8_t ep_addr) const {
  if ((ep_addr & 0x7Fu) == 0) return true;
  return configured() && (ep_addr == kDataOut || ep_addr == kDataIn || ep_addr == kNotify);
}

bool UsbCdcAcm::set_halt(std::uint8_t ep_addr, bool halt) {
  if (!endpoint_exists(ep_addr)) return false;
  if ((ep_addr & 0x7Fu) == 0) return true;  // the default pipe's halt need not be implemented (9.4.5): accepted, no effect
  if (halt) {
    halted_ = static_cast<std::uint8_t>(halted_ | halt_bit(ep_addr));
    usb_.stall(ep_addr);  // a queued IN packet is dropped with it
    if (ep_addr == kDataIn) in_busy_ = false;
    return true;
  }
  halted_ = static_cast<std::uint8_t>(halted_ & ~halt_bit(ep_addr));
  usb_.clear_stall(ep_addr);  // also resets the data toggle, halted or not
  if (ep_addr == kDataOut) arm_data_out();
  if (ep_addr == kDataIn) poll();
  return true;
}

void UsbCdcAcm::on_setup(const std::uint8_t* s) {
  const std::uint8_t request_type = s[0], request = s[1];
  const auto w_value = static_cast<std::uint16_t>(s[2] | (s[3] << 8));
  const auto w_index = static_cast<std::uint16_t>(s[4] | (s[5] << 8));
  const auto w_length = static_cast<std::uint16_t>(s[6] | (s[7] << 8));
  ctrl_in_active_ = false;
  expect_line_coding_ = false;
  static constexpr std::uint8_t kZero[2] = {0, 0};

  switch (request_type) {
    case 0x80:  // device to host, standard, device
      if (request == kGetDescriptor && get_descriptor(w_value, w_length)) return;
      if (request == kGetConfiguration) return control_in(&configuration_, 1, w_length);
      if (request == kGetStatus) return control_in(kZero, 2, w_length);
      break;
    case 0x81:  // interface
      if (request == kGetStatus) return control_in(kZero, 2, w_length);
      if (request == kGetInterface) return control_in(kZero, 1, w_length);
      break;
    case 0x82:  // endpoint: GET_STATUS says whether it is halted
      if (request == kGetStatus && endpoint_exists(lo(w_index))) {
        ctrl_buf_[0] = halted(lo(w_index)) ? 1 : 0;
        ctrl_buf_[1] = 0;
        return control_in(ctrl_buf_, 2, w_length);
      }
      break;
    case 0x02:  // host to device, standard, endpoint: the halt feature
      if ((request == kSetFeature || request == kClearFeature) && w_value == kEndpointHalt &&
          set_halt(lo(w_index), request == kSetFeature))
        return control_status_in();
      break;
    case 0x00:  // host to device, standard, device
      if (request == kSetAddress) {
        usb_.set_address(static_cast<std::uint8_t>(w_value & 0x7Fu));
        return control_status_in();
      }
      if (request == kSetConfiguration && w_value <= 1) {
        set_configuration(static_cast<std::uint8_t>(w_value));
        return control_status_in();
      }
      break;
    case 0x01:  // interface
      if (request == kSetInterface && w_value == 0) return control_status_in();
      break;
    case 0x21:  // host to device, class, interface
      if (request == kSetLineCoding && w_length == sizeof line_coding_) {
        expect_line_coding_ = true;
        usb_.arm_out(0);
        return;
      }
      if (request == kSetControlLineState) {
        set_control_lines(w_value);
        return control_status_in();
      }
      if (request == kSendBreak) return control_status_in();
      break;
    case 0xA1:  // device to host, class, interface
      if (request == kGetLineCoding) return control_in(line_coding_, sizeof line_coding_, w_length);
      break;
    default:
      break;
  }
  control_stall();
}

void UsbCdcAcm::on_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) {
  if (ep == 0) {
    if (expect_line_coding_ && n == sizeof line_coding_) {
      for (std::size_t i = 0; i < n; ++i) line_coding_[i] = data[i];
      expect_line_coding_ = false;
      control_status_in();
    }
    usb_.arm_out(0);  // status stage of an IN transfer, or ready for the next SETUP
    return;
  }
  if (ep != (kDataOut & 0x7Fu)) return;
  rx_.push(data, n);  // armed only with room for a whole packet, so this always fits
  if (!halted(kDataOut)) arm_data_out();
}

void UsbCdcAcm::on_in_done(std::uint8_t ep) {
  if (ep == 0) {
    if (ctrl_in_active_) control_in_next();
    return;
  }
  if (ep == (kDataIn & 0x7Fu)) {
    in_busy_ = false;
    poll();
  }
}

}  // namespace magtrack::fw::drivers
