#include "sim/host/usb_host_port.hpp"

#include <algorithm>
#include <cerrno>
#include <cstring>

namespace magtrack::fw::sim {
namespace {

constexpr std::uint8_t kDirIn = 0x80;
constexpr std::uint8_t kGetDescriptor = 6, kSetAddress = 5, kSetConfiguration = 9;
constexpr std::uint16_t kDeviceDescriptor = 0x0100, kConfigurationDescriptor = 0x0200;

std::uint16_t le16(const std::uint8_t* p) { return static_cast<std::uint16_t>(p[0] | (p[1] << 8)); }

void make_setup(std::uint8_t* s, std::uint8_t type, std::uint8_t request, std::uint16_t value, std::uint16_t index,
                std::uint16_t length) {
  s[0] = type;
  s[1] = request;
  s[2] = static_cast<std::uint8_t>(value);
  s[3] = static_cast<std::uint8_t>(value >> 8);
  s[4] = static_cast<std::uint8_t>(index);
  s[5] = static_cast<std::uint8_t>(index >> 8);
  s[6] = static_cast<std::uint8_t>(length);
  s[7] = static_cast<std::uint8_t>(length >> 8);
}

}  // namespace

// ---- the device's side ------------------------------------------------------------------------------

void UsbHostPort::open_endpoint(std::uint8_t ep_addr, hw::UsbEpType, std::uint16_t) {
  Endpoint& e = endpoint(ep_addr);
  e.opened = true;
  if ((ep_addr & kDirIn) != 0) e.in_stalled = false;
  else e.out_stalled = false;
}

bool UsbHostPort::write_packet(std::uint8_t ep, const std::uint8_t* data, std::size_t n) {
  Endpoint& e = endpoint(ep);
  if (e.in_full || n > kMaxPacket) return false;
  if (n > 0) std::memcpy(e.in, data, n);
  e.in_n = n;
  e.in_full = true;
  return true;
}

void UsbHostPort::stall(std::uint8_t ep_addr) {
  Endpoint& e = endpoint(ep_addr);
  if ((ep_addr & kDirIn) != 0) {
    e.in_stalled = true;
    e.in_full = false;  // the queued packet is dropped with the stall
  } else {
    e.out_stalled = true;
  }
}

void UsbHostPort::clear_stall(std::uint8_t ep_addr) {
  Endpoint& e = endpoint(ep_addr);
  if ((ep_addr & kDirIn) != 0) e.in_stalled = false;
  else e.out_stalled = false;
}

bool UsbHostPort::halted(std::uint8_t ep_addr) const {
  const Endpoint& e = endpoint(ep_addr);
  return (ep_addr & kDirIn) != 0 ? e.in_stalled : e.out_stalled;
}

// ---- the host's side --------------------------------------------------------------------------------

bool UsbHostPort::take_in(std::uint8_t ep, std::uint8_t* out, std::size_t& n) {
  Endpoint& e = endpoint(ep);
  if (!e.in_full) return false;
  n = e.in_n;
  if (n > 0) std::memcpy(out, e.in, n);
  e.in_full = false;
  device_.on_in_done(ep & 0x0F);
  return true;
}

bool UsbHostPort::give_out(std::uint8_t ep, const std::uint8_t* data, std::size_t n) {
  Endpoint& e = endpoint(ep);
  if (!e.out_armed || n > kMaxPacket) return false;
  e.out_armed = false;
  device_.on_out(ep & 0x0F, data, n);
  return true;
}

int UsbHostPort::status_in() {
  Endpoint& e0 = endpoint(0);
  if (e0.in_stalled) return -EPIPE;
  std::uint8_t zlp[kMaxPacket];
  std::size_t n = 0;
  if (!take_in(0, zlp, n)) return -ETIMEDOUT;
  return n == 0 ? 0 : -EPROTO;
}

int UsbHostPort::control_read(std::uint8_t* data, std::size_t length) {
  std::size_t got = 0;
  for (;;) {
    if (endpoint(0).in_stalled) return -EPIPE;
    std::uint8_t packet[kMaxPacket];
    std::size_t n = 0;
    if (!take_in(0, packet, n)) return -ETIMEDOUT;
    const std::size_t keep = std::min(n, length - got);
    std::memcpy(data + got, packet, keep);
    got += keep;
    if (n < kMaxPacket || got >= length) break;
  }
  // Status stage: the host's zero-length OUT packet.
  if (!give_out(0, nullptr, 0)) return endpoint(0).out_stalled ? -EPIPE : -ETIMEDOUT;
  return static_cast<int>(got);
}

int UsbHostPort::control_write(const std::uint8_t* data, std::size_t length) {
  for (std::size_t sent = 0; sent < length;) {
    if (endpoint(0).out_stalled) return -EPIPE;
    const std::size_t n = std::min(kMaxPacket, length - sent);
    if (!give_out(0, data + sent, n)) return -ETIMEDOUT;
    sent += n;
  }
  const int s = status_in();
  return s < 0 ? s : static_cast<int>(length);
}

int UsbHostPort::control(const std::uint8_t* setup, std::uint8_t* data) {
  if (!pull_up_) return -ENODEV;
  Endpoint& e0 = endpoint(0);
  e0.in_stalled = e0.out_stalled = false;  // a SETUP ends a control endpoint's stall
  e0.in_full = false;
  device_.on_setup(setup);
  if (e0.in_stalled || e0.out_stalled) return -EPIPE;
  const std::size_t length = le16(setup + 6);
  if (length == 0) return status_in();
  return (setup[0] & kDirIn) != 0 ? control_read(data, length) : control_write(data, length);
}

bool UsbHostPort::enumerate(std::uint8_t address, std::vector<std::uint8_t>& descriptors, std::string& why) {
  if (!pull_up_) {
    why = "the device has not connected its D+ pull-up (no VBUS?)";
    return false;
  }
  device_.on_bus_reset();
  std::uint8_t setup[8];
  std::uint8_t device[64] = {};
  make_setup(setup, kDirIn, kGetDescriptor, kDeviceDescriptor, 0, sizeof device);
  const int dn = control(setup, device);
  if (dn != 18 || device[1] != 1) {
    why = "GET_DESCRIPTOR(device) failed (" + std::to_string(dn) + ")";
    return false;
  }
  make_setup(setup, 0x00, kSetAddress, address, 0, 0);
  if (const int r = control(setup, nullptr); r != 0) {
    why = "SET_ADDRESS failed (" + std::to_string(r) + ")";
    return false;
  }
  std::uint8_t head[9] = {};
  make_setup(setup, kDirIn, kGetDescriptor, kConfigurationDescriptor, 0, sizeof head);
  if (control(setup, head) != 9 || head[1] != 2) {
    why = "GET_DESCRIPTOR(configuration) failed";
    return false;
  }
  std::vector<std::uint8_t> config(le16(head + 2));
  make_setup(setup, kDirIn, kGetDescriptor, kConfigurationDescriptor, 0, static_cast<std::uint16_t>(config.size()));
  if (control(setup, config.data()) != static_cast<int>(config.size())) {
    why = "GET_DESCRIPTOR(configuration, wTotalLength) failed";
    return false;
  }
  make_setup(setup, 0x00, kSetConfiguration, config[5], 0, 0);  // bConfigurationValue
  if (const int r = control(setup, nullptr); r != 0) {
    why = "SET_CONFIGURATION failed (" + std::to_string(r) + ")";
    return false;
  }
  descriptors.assign(device, device + 18);
  descriptors.insert(descriptors.end(), config.begin(), config.end());
  return true;
}

// ---- URBs -------------------------------------------------------------------------------------------

int UrbQueue::submit(Urb urb) {
  if (unplugged_) return ENODEV;
  urb.actual = 0;
  urb.status = 0;
  if (urb.type == Type::kControl) {
    if (urb.data.size() < 8) return EINVAL;
    const int r = port_.control(urb.data.data(), urb.data.data() + 8);
    urb.status = r < 0 ? r : 0;
    urb.actual = r < 0 ? 0 : static_cast<std::size_t>(r);
    completed_.push_back(std::move(urb));
    return 0;
  }
  if (urb.type != Type::kBulk) return EINVAL;
  pending_.push_back(std::move(urb));
  pump();
  return 0;
}

bool UrbQueue::discard(std::uint64_t tag) {
  const auto it = std::find_if(pending_.begin(), pending_.end(), [tag](const Urb& u) { return u.tag == tag; });
  if (it == pending_.end()) return false;
  it->status = -ENOENT;
  completed_.push_back(std::move(*it));
  pending_.erase(it);
  return true;
}

bool UrbQueue::pump_in(Urb& urb) {
  const std::uint8_t ep = urb.endpoint & 0x0F;
  if (port_.halted(urb.endpoint)) {
    urb.status = -EPIPE;
    return true;
  }
  while (urb.actual < urb.data.size()) {
    std::uint8_t packet[UsbHostPort::kMaxPacket];
    std::size_t n = 0;
    if (!port_.take_in(ep, packet, n)) return false;
    // A packet larger than the room left is babble (-EOVERFLOW); the firmware never sends one into a
    // buffer of whole packets.
    const std::size_t room = urb.data.size() - urb.actual;
    if (n > room) {
      std::memcpy(urb.data.data() + urb.actual, packet, room);
      urb.actual += room;
      urb.status = -EOVERFLOW;
      return true;
    }
    std::memcpy(urb.data.data() + urb.actual, packet, n);
    urb.actual += n;
    if (n < UsbHostPort::kMaxPacket) return true;  // a short packet ends the transfer
  }
  return true;
}

bool UrbQueue::pump_out(Urb& urb) {
  const std::uint8_t ep = urb.endpoint & 0x0F;
  if (port_.halted(urb.endpoint)) {
    urb.status = -EPIPE;
    return true;
  }
  while (urb.actual < urb.data.size()) {
    const std::size_t n = std::min(UsbHostPort::kMaxPacket, urb.data.size() - urb.actual);
    if (!port_.give_out(ep, urb.data.data() + urb.actual, n)) return false;
    urb.actual += n;
  }
  return true;
}

void UrbQueue::pump() {
  for (bool moved = true; moved;) {
    moved = false;
    std::uint32_t busy = 0;  // endpoints whose oldest URB is still pending: later ones wait behind it
    for (auto it = pending_.begin(); it != pending_.end();) {
      const std::uint32_t bit = 1u << ((it->endpoint & 0x0F) + ((it->endpoint & kDirIn) != 0 ? 16 : 0));
      if ((busy & bit) != 0) {
        ++it;
        continue;
      }
      const bool done = (it->endpoint & kDirIn) != 0 ? pump_in(*it) : pump_out(*it);
      if (!done) {
        busy |= bit;
        ++it;
        continue;
      }
      completed_.push_back(std::move(*it));
      it = pending_.erase(it);
      moved = true;
    }
  }
}

std::optional<UrbQueue::Urb> UrbQueue::reap() {
  if (completed_.empty()) return std::nullopt;
  Urb u = std::move(completed_.front());
  completed_.pop_front();
  return u;
}

void UrbQueue::unplug() {
  unplugged_ = true;
  for (Urb& u : pending_) {
    u.status = -ENODEV;
    completed_.push_back(std::move(u));
  }
  pending_.clear();
}

}  // namespace magtrack::fw::sim
