#include "board/stm32f405/otg_fs_device.hpp"

#include "board/stm32f405/registers.hpp"

namespace magtrack::fw::stm32 {
namespace {

inline Reg& r(std::uintptr_t addr) { return *reinterpret_cast<Reg*>(addr); }

constexpr std::uint32_t kEpena = 1u << 31, kEpdis = 1u << 30, kSd0pid = 1u << 28, kSnak = 1u << 27,
                        kCnak = 1u << 26, kStall = 1u << 21, kUsbaep = 1u << 15;
constexpr std::uint32_t kRxflvl = 1u << 4, kUsbsusp = 1u << 11, kUsbrst = 1u << 12, kEnumdne = 1u << 13,
                        kIepint = 1u << 18, kOepint = 1u << 19, kWkupint = 1u << 31;
constexpr std::uint32_t kSdis = 1u << 1;  // DCTL: soft disconnect (DP pull-up off)

bool wait_clear(std::uintptr_t addr, std::uint32_t mask) {
  for (std::uint32_t i = 0; i < 200'000; ++i)
    if ((r(addr) & mask) == 0) return true;
  return false;
}
bool wait_set(std::uintptr_t addr, std::uint32_t mask) {
  for (std::uint32_t i = 0; i < 200'000; ++i)
    if ((r(addr) & mask) != 0) return true;
  return false;
}
void spin(std::uint32_t n) {
  for (std::uint32_t i = n; i != 0; --i) __asm volatile("nop");
}

}  // namespace

bool OtgFsDevice::init() {
  // PA11 (DM), PA12 (DP): alternate function 10, very high speed.
  r(rcc::kAhb1enr) |= 1u;
  const std::uintptr_t pa = gpio::kPortA;
  gpio::at(pa, gpio::kAfrh) = (gpio::at(pa, gpio::kAfrh) & ~(0xFFu << 12)) | (0xAAu << 12);
  gpio::at(pa, gpio::kOspeedr) |= (0x3u << 22) | (0x3u << 24);
  gpio::at(pa, gpio::kModer) = (gpio::at(pa, gpio::kModer) & ~((0x3u << 22) | (0x3u << 24))) | (0x2u << 22) | (0x2u << 24);
  r(rcc::kAhb2enr) |= (1u << 7);  // OTGFSEN
  const std::uint32_t readback = r(rcc::kAhb2enr);
  (void)readback;

  // Core soft reset once the AHB master is idle.
  if (!wait_set(otg::kGrstctl, 1u << 31)) return false;
  r(otg::kGrstctl) |= 1u;
  if (!wait_clear(otg::kGrstctl, 1u)) return false;
  spin(1000);

  // Forced device mode, full-speed PHY, turnaround 6 (AHB >= 32 MHz).
  r(otg::kGusbcfg) = (1u << 30) | (0x6u << 10) | (1u << 6);
  spin(25 * 168'000 / 4);  // ~25 ms for the mode change
  r(otg::kGccfg) = (1u << 16) | (1u << 21);  // transceiver on, no VBUS sensing (bus powered)
  r(otg::kPcgcctl) = 0;
  r(otg::kDcfg) = 0x3u;  // full speed, address 0

  r(otg::kGrxfsiz) = 128;
  r(otg::kDieptxf0) = (32u << 16) | 128u;
  r(otg::kDieptxf1) = (128u << 16) | 160u;        // EP1 IN
  r(otg::kDieptxf1 + 4) = (16u << 16) | 288u;     // EP2 IN
  r(otg::kGrstctl) = (0x10u << 6) | (1u << 5);    // flush all TX FIFOs
  wait_clear(otg::kGrstctl, 1u << 5);
  r(otg::kGrstctl) = (1u << 4);                   // flush RX FIFO
  wait_clear(otg::kGrstctl, 1u << 4);

  r(otg::kDiepmsk) = 1u;                 // XFRC
  r(otg::kDoepmsk) = 1u | (1u << 3);     // XFRC, STUP
  r(otg::kDaintmsk) = 0xFFFFFFFFu;
  r(otg::kGintmsk) = kRxflvl | kUsbsusp | kUsbrst | kEnumdne | kIepint | kOepint | kWkupint;
  r(otg::kGintsts) = 0xFFFFFFFFu;
  r(otg::kGahbcfg) = 0;                  // polled: no interrupt to the NVIC
  r(otg::kDctl) |= kSdis;                // not connected until VBUS is seen (set_pull_up)
  ready_ = true;
  return true;
}

void OtgFsDevice::arm_setup() {
  if ((r(otg::doepctl(0)) & kEpena) != 0) return;
  r(otg::doeptsiz(0)) = (3u << 29) | (1u << 19) | 64u;
  r(otg::doepctl(0)) |= kEpena | kCnak;
}

void OtgFsDevice::bus_reset() {
  for (unsigned n = 0; n < kEndpoints; ++n) {
    r(otg::doepctl(n)) |= kSnak;
    r(otg::diepint(n)) = 0xFFu;
    r(otg::doepint(n)) = 0xFFu;
  }
  r(otg::kGrstctl) = (0x10u << 6) | (1u << 5);
  wait_clear(otg::kGrstctl, 1u << 5);
  r(otg::kDcfg) &= ~(0x7Fu << 4);
  for (std::size_t& len : out_len_) len = 0;
  if (events_ != nullptr) events_->on_bus_reset();  // opens EP0 and arms it for SETUP
  arm_setup();
}

void OtgFsDevice::set_address(std::uint8_t address) {
  r(otg::kDcfg) = (r(otg::kDcfg) & ~(0x7Fu << 4)) | (static_cast<std::uint32_t>(address & 0x7Fu) << 4);
}

void OtgFsDevice::open_endpoint(std::uint8_t ep_addr, hw::UsbEpType type, std::uint16_t max_packet) {
  const unsigned n = ep_addr & 0x7Fu;
  if (n >= kEndpoints) return;
  const bool in = (ep_addr & 0x80u) != 0;
  if (n == 0) {  // EP0: MPSIZ 0 = 64 bytes
    if (in) r(otg::diepctl(0)) = (r(otg::diepctl(0)) & ~0x3u);
    return;
  }
  const std::uint32_t common = max_packet | (static_cast<std::uint32_t>(type) << 18) | kSd0pid | kUsbaep;
  if (in) {
    r(otg::diepctl(n)) = common | (n << 22) | kSnak;
  } else {
    out_mps_[n] = max_packet > 64 ? 64 : max_packet;
    r(otg::doepctl(n)) = common | kSnak;
  }
}

bool OtgFsDevice::write_packet(std::uint8_t ep, const std::uint8_t* data, std::size_t n) {
  if (!ready_ || ep >= kEndpoints || n > 64) return false;
  if ((r(otg::diepctl(ep)) & kEpena) != 0) return false;  // previous packet still queued
  const std::uint32_t words = static_cast<std::uint32_t>((n + 3) / 4);
  r(otg::dieptsiz(ep)) = (1u << 19) | static_cast<std::uint32_t>(n);
  r(otg::diepctl(ep)) |= kEpena | kCnak;
  for (std::uint32_t w = 0; w < words; ++w) {
    std::uint32_t v = 0;
    for (std::uint32_t b = 0; b < 4; ++b) {
      const std::size_t i = 4 * w + b;
      if (i < n) v |= static_cast<std::uint32_t>(data[i]) << (8 * b);
    }
    r(otg::fifo(ep)) = v;
  }
  return true;
}

void OtgFsDevice::arm_out(std::uint8_t ep) {
  if (!ready_ || ep >= kEndpoints) return;
  if ((r(otg::doepctl(ep)) & kEpena) != 0) return;  // already armed
  if (ep == 0) {
    arm_setup();
    return;
  }
  r(otg::doeptsiz(ep)) = (1u << 19) | out_mps_[ep];
  r(otg::doepctl(ep)) |= kEpena | kCnak;
}

void OtgFsDevice::stall(std::uint8_t ep_addr) {
  const unsigned n = ep_addr & 0x7Fu;
  if (!ready_ || n >= kEndpoints) return;
  if ((ep_addr & 0x80u) != 0) {
    std::uint32_t v = r(otg::diepctl(n)) | kStall;
    const bool queued = (v & kEpena) != 0;
    if (queued) v |= kEpdis;
    r(otg::diepctl(n)) = v;
    if (queued && n != 0) {  // the packet it held is dropped (hw::UsbDeviceController::stall)
      wait_clear(otg::diepctl(n), kEpena);
      flush_tx_fifo(n);
    }
  } else {
    r(otg::doepctl(n)) |= kStall;
  }
}

void OtgFsDevice::flush_tx_fifo(unsigned n) {
  r(otg::kGrstctl) = (static_cast<std::uint32_t>(n) << 6) | (1u << 5);  // TXFNUM = n, TXFFLSH
  wait_clear(otg::kGrstctl, 1u << 5);
}

void OtgFsDevice::clear_stall(std::uint8_t ep_addr) {
  const unsigned n = ep_addr & 0x7Fu;
  if (!ready_ || n == 0 || n >= kEndpoints) return;
  // SD0PID: the next data packet is DATA0 (bulk and interrupt endpoints).
  if ((ep_addr & 0x80u) != 0) r(otg::diepctl(n)) = (r(otg::diepctl(n)) & ~kStall) | kSd0pid;
  else r(otg::doepctl(n)) = (r(otg::doepctl(n)) & ~kStall) | kSd0pid;
}

void OtgFsDevice::set_pull_up(bool on) {
  if (!ready_) return;
  if (on) r(otg::kDctl) &= ~kSdis;
  else r(otg::kDctl) |= kSdis;
}

void OtgFsDevice::read_rx_fifo() {
  const std::uint32_t status = r(otg::kGrxstsp);
  const unsigned ep = status & 0xFu;
  const std::size_t count = (status >> 4) & 0x7FFu;
  const unsigned pktsts = (status >> 17) & 0xFu;
  const std::size_t words = (count + 3) / 4;
  std::uint8_t* dst = nullptr;
  std::size_t room = 0;
  if (pktsts == 6) {  // SETUP data
    dst = setup_;
    room = sizeof setup_;
  } else if (pktsts == 2 && ep < kEndpoints) {  // OUT data
    dst = out_buf_[ep] + out_len_[ep];
    room = sizeof out_buf_[ep] - out_len_[ep];
    out_len_[ep] += count < room ? count : room;
  }
  for (std::size_t w = 0; w < words; ++w) {
    const std::uint32_t v = r(otg::fifo(0));
    for (std::size_t b = 0; b < 4; ++b) {
      const std::size_t i = 4 * w + b;
      if (dst != nullptr && i < count && i < room) dst[i] = static_cast<std::uint8_t>(v >> (8 * b));
    }
  }
  if (events_ == nullptr) return;
  if (pktsts == 4) {  // SETUP stage done
    events_->on_setup(setup_);
    arm_setup();
  } else if (pktsts == 3 && ep < kEndpoints) {  // OUT transfer complete
    const std::size_t n = out_len_[ep];
    out_len_[ep] = 0;
    events_->on_out(static_cast<std::uint8_t>(ep), out_buf_[ep], n);
  }
}

void OtgFsDevice::poll() {
  if (!ready_) return;
  for (int budget = 32; budget > 0; --budget) {
    const std::uint32_t sts = r(otg::kGintsts);
    if ((sts & kUsbrst) != 0) {
      r(otg::kGintsts) = kUsbrst;
      bus_reset();
      continue;
    }
    if ((sts & kEnumdne) != 0) {
      r(otg::kGintsts) = kEnumdne;
      r(otg::diepctl(0)) &= ~0x3u;         // 64-byte EP0
      r(otg::kDctl) |= (1u << 8);          // clear global IN NAK
      continue;
    }
    if ((sts & kUsbsusp) != 0) {
      r(otg::kGintsts) = kUsbsusp;
      if (events_ != nullptr) events_->on_suspend();
      continue;
    }
    if ((sts & kWkupint) != 0) {
      r(otg::kGintsts) = kWkupint;
      if (events_ != nullptr) events_->on_resume();
      continue;
    }
    if ((sts & kRxflvl) != 0) {
      read_rx_fifo();
      continue;
    }
    if ((sts & kIepint) != 0) {
      const std::uint32_t daint = r(otg::kDaint);
      for (unsigned n = 0; n < kEndpoints; ++n) {
        if ((daint & (1u << n)) == 0) continue;
        const std::uint32_t flags = r(otg::diepint(n));
        r(otg::diepint(n)) = flags;
        if ((flags & 1u) != 0 && events_ != nullptr) events_->on_in_done(static_cast<std::uint8_t>(n));
      }
      continue;
    }
    if ((sts & kOepint) != 0) {
      const std::uint32_t daint = r(otg::kDaint);
      for (unsigned n = 0; n < kEndpoints; ++n)
        if ((daint & (1u << (16 + n))) != 0) r(otg::doepint(n)) = r(otg::doepint(n));  // data came via the RX FIFO
      continue;
    }
    return;
  }
}

const char* unique_id_string() {
  static char text[25] = {};
  constexpr char kHex[] = "0123456789ABCDEF";
  for (unsigned i = 0; i < 12; ++i) {
    const auto byte = *reinterpret_cast<const volatile std::uint8_t*>(kUniqueId + i);
    text[2 * i] = kHex[byte >> 4];
    text[2 * i + 1] = kHex[byte & 0xFu];
  }
  return text;
}

}  // namespace magtrack::fw::stm32
