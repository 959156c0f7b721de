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

constexpr const char* kManufacturer = "magtrack";
constexpr const char* kProduct = "magtrack sensor array";

// CDC PSTN requests (CDC 1.2 PSTN table 13).
constexpr std::uint8_t kSetLineCoding = 0x20, kGetLineCoding = 0x21, kSetControlLineState = 0x22,
                       kSendBreak = 0x23;
constexpr std::uint8_t kClassInterfaceOut = 0x21, kClassInterfaceIn = 0xA1;

}  // namespace

UsbCdcAcm::UsbCdcAcm(hw::UsbDeviceController& usb, const char* serial)
    : usb_(usb),
      strings_{kManufacturer, kProduct, serial},
      descriptors_{kDeviceDescriptor, kConfigDescriptor, sizeof kConfigDescriptor, strings_, 3},
      core_(usb, *this) {}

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

std::uint32_t UsbCdcAcm::baud() const {
  return static_cast<std::uint32_t>(line_coding_[0]) | (static_cast<std::uint32_t>(line_coding_[1]) << 8) |
         (static_cast<std::uint32_t>(line_coding_[2]) << 16) | (static_cast<std::uint32_t>(line_coding_[3]) << 24);
}

void UsbCdcAcm::poll() {
  if (!configured() || in_busy_ || suspended() || halted(kDataIn)) return;
  std::uint8_t packet[kPacket];
  const std::size_t n = tx_.pop(packet, kPacket);
  if (n == 0 && last_in_len_ != kPacket) return;  // nothing to send, no transfer to terminate
  // n == 0 after a full packet: a zero-length packet ends the transfer so the host's read returns.
  if (usb_.write_packet(kDataIn & 0x7Fu, packet, n)) {
    in_busy_ = true;
    last_in_len_ = n;
  }
}

bool UsbCdcAcm::has_endpoint(std::uint8_t ep_addr) const {
  return ep_addr == kDataOut || ep_addr == kDataIn || ep_addr == kNotify;
}

// Configured: open the endpoints. Deconfigured (or reset, or unplugged): the port is closed and
// nothing queued survives.
void UsbCdcAcm::on_configured(bool configured) {
  in_busy_ = false;
  last_in_len_ = 0;
  out_waiting_ = false;
  if (!configured) {
    dtr_ = false;
    tx_.clear();
    return;
  }
  usb_.open_endpoint(kDataOut, hw::UsbEpType::kBulk, kPacket);
  usb_.open_endpoint(kDataIn, hw::UsbEpType::kBulk, kPacket);
  usb_.open_endpoint(kNotify, hw::UsbEpType::kInterrupt, 8);
  arm_data_out();
}

void UsbCdcAcm::on_suspend(bool suspended) {
  if (suspended) tx_.clear();  // the host is not reading: what it finds on resume should be new
}

// DTR is the host's "port open". When it falls, whatever is queued was meant for the reader that
// left: dropped, so the next one that opens the port starts with fresh frames.
void UsbCdcAcm::set_control_lines(std::uint16_t w_value) {
  const bool dtr = (w_value & 0x1u) != 0;
  if (dtr_ && !dtr) tx_.clear();
  dtr_ = dtr;
}

bool UsbCdcAcm::on_class_request(UsbDeviceCore& core, const UsbSetup& s) {
  if (s.request_type == kClassInterfaceOut) {
    if (s.request == kSetLineCoding && s.length == sizeof line_coding_) return core.receive(s);
    if (s.request == kSetControlLineState) {
      set_control_lines(s.value);
      core.acknowledge();
      return true;
    }
    if (s.request == kSendBreak) {
      core.acknowledge();
      return true;
    }
  }
  if (s.request_type == kClassInterfaceIn && s.request == kGetLineCoding) {
    core.reply(line_coding_, sizeof line_coding_, s.length);
    return true;
  }
  return false;
}

void UsbCdcAcm::on_control_data(const UsbSetup& s, const std::uint8_t* data, std::size_t n) {
  if (s.request != kSetLineCoding || n != sizeof line_coding_) return;
  for (std::size_t i = 0; i < n; ++i) line_coding_[i] = data[i];
}

void UsbCdcAcm::on_halt(std::uint8_t ep_addr, bool halted) {
  if (halted) {
    if (ep_addr == kDataIn) in_busy_ = false;  // the controller dropped the queued packet
    return;
  }
  if (ep_addr == kDataOut) arm_data_out();
  if (ep_addr == kDataIn) poll();
}

void UsbCdcAcm::on_data_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) {
  if (ep != (kDataOut & 0x7Fu)) return;
  rx_.push(data, n);  // armed only with room for a whole packet, so this always fits
  if (!halted(kDataOut)) arm_data_out();
}

void UsbCdcAcm::on_data_in_done(std::uint8_t ep) {
  if (ep != (kDataIn & 0x7Fu)) return;
  in_busy_ = false;
  poll();
}

}  // namespace magtrack::fw::drivers
