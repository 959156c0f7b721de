// libusb-1.0 transport for the firmware's CDC-ACM function (docs/devices.md).
//
// The data interface (class 0x0A) has one bulk-IN and one bulk-OUT endpoint. Opening detaches the
// kernel's cdc_acm driver from both interfaces (re-attached on close), claims them and sends
// SET_CONTROL_LINE_STATE(DTR | RTS) to the communication interface: the firmware only sends while DTR
// is set. A reader thread keeps `transfers` asynchronous bulk-IN transfers in flight and pushes what
// each brings, stamped with the host time, into a lock-free SPSC ChunkRing that read() pops (a full
// ring drops and counts). An unplug completes the transfers with NO_DEVICE: read() then hands out what
// is left in the ring and reports kDisconnected (or, with UsbOptions::reconnect, waits for the device
// with the same serial number and reopens it, counting reconnects).
//
// Not run on hardware in this tree's tests (no device attached): see docs/devices.md.
#include <libusb.h>

#include <fmt/core.h>

#include <atomic>
#include <mutex>
#include <thread>

#include "magtrack/chunk_ring.hpp"
#include "magtrack/error.hpp"
#include "magtrack/transports.hpp"
#include "usb_devices.hpp"

namespace magtrack {
namespace {

constexpr std::uint8_t kClassComm = 0x02;
constexpr std::uint8_t kClassData = 0x0A;
constexpr std::uint8_t kSetControlLineState = 0x22;
// bmRequestType: host to device, class request, to an interface.
constexpr std::uint8_t kClassInterfaceOut = 0x21;
constexpr std::uint16_t kLineDtr = 0x1, kLineRts = 0x2;

std::string usb_error_text(int code) { return libusb_strerror(static_cast<libusb_error>(code)); }

std::string hex_id(std::uint16_t vid, std::uint16_t pid) { return fmt::format("{:04x}:{:04x}", vid, pid); }

class UsbContext {
 public:
  UsbContext() {
    const int r = libusb_init(&ctx_);
    if (r < 0) throw Error("usb: cannot initialise libusb: " + usb_error_text(r));
  }
  ~UsbContext() { libusb_exit(ctx_); }
  UsbContext(const UsbContext&) = delete;
  UsbContext& operator=(const UsbContext&) = delete;
  libusb_context* get() const { return ctx_; }

 private:
  libusb_context* ctx_ = nullptr;
};

class DeviceListGuard {
 public:
  explicit DeviceListGuard(libusb_context* ctx) {
    const ssize_t n = libusb_get_device_list(ctx, &list_);
    if (n < 0) throw Error("usb: cannot list devices: " + usb_error_text(static_cast<int>(n)));
    count_ = static_cast<std::size_t>(n);
  }
  ~DeviceListGuard() { libusb_free_device_list(list_, 1); }
  DeviceListGuard(const DeviceListGuard&) = delete;
  DeviceListGuard& operator=(const DeviceListGuard&) = delete;
  std::span<libusb_device*> devices() const { return {list_, count_}; }

 private:
  libusb_device** list_ = nullptr;
  std::size_t count_ = 0;
};

std::string read_string(libusb_device_handle* h, std::uint8_t index) {
  if (index == 0) return {};
  unsigned char buf[256] = {};
  const int n = libusb_get_string_descriptor_ascii(h, index, buf, sizeof buf);
  if (n <= 0) return {};
  return std::string(reinterpret_cast<const char*>(buf), static_cast<std::size_t>(n));
}

std::string port_path(libusb_device* dev) {
  std::uint8_t ports[8] = {};
  const int n = libusb_get_port_numbers(dev, ports, sizeof ports);
  std::string s = std::to_string(libusb_get_bus_number(dev));
  for (int i = 0; i < n; ++i) s += (i == 0 ? "-" : ".") + std::to_string(ports[i]);
  return s;
}

struct Candidate {
  libusb_device* device = nullptr;
  std::string serial;
  std::string product;
  int open_error = 0;  // libusb error when the device could not be opened to read its strings
};

std::vector<Candidate> matching_devices(libusb_device* const* begin, std::size_t n, std::uint16_t vid,
                                        std::uint16_t pid) {
  std::vector<Candidate> out;
  for (std::size_t i = 0; i < n; ++i) {
    libusb_device* dev = begin[i];
    libusb_device_descriptor d{};
    if (libusb_get_device_descriptor(dev, &d) != 0 || d.idVendor != vid || d.idProduct != pid) continue;
    Candidate c;
    c.device = dev;
    libusb_device_handle* h = nullptr;
    c.open_error = libusb_open(dev, &h);
    if (c.open_error == 0) {
      c.serial = read_string(h, d.iSerialNumber);
      c.product = read_string(h, d.iProduct);
      libusb_close(h);
    }
    out.push_back(c);
  }
  return out;
}

class UsbTransport final : public Transport {
 public:
  UsbTransport(std::uint16_t vid, std::uint16_t pid, std::string serial, const UsbOptions& options)
      : vid_(vid), pid_(pid), wanted_serial_(std::move(serial)), options_(options),
        ring_(options.ring_slots, options.transfer_bytes) {
    if (std::string why; !options.IsValid(&why)) throw Error(why);
    open_device(wanted_serial_);
  }
  ~UsbTransport() override { close_device(); }
  UsbTransport(const UsbTransport&) = delete;
  UsbTransport& operator=(const UsbTransport&) = delete;

  ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept override {
    std::uint64_t t = 0;
    std::size_t n = ring_.pop(out, t);
    if (n == 0 && !disconnected_.load(std::memory_order_acquire) && ring_.wait_readable(timeout))
      n = ring_.pop(out, t);
    if (n > 0) {
      bytes_read_ += n;
      return ReadResult{n, ReadStatus::kData, t};
    }
    if (!disconnected_.load(std::memory_order_acquire)) return ReadResult{};
    if (!options_.reconnect) return ReadResult{0, ReadStatus::kDisconnected, 0};
    try_reconnect(timeout);
    return ReadResult{};
  }

  void write(std::span<const std::uint8_t> bytes) override {
    std::lock_guard<std::mutex> lock(handle_mutex_);
    if (handle_ == nullptr || disconnected_.load()) throw Error(description_ + ": disconnected");
    while (!bytes.empty()) {
      int done = 0;
      const int len = static_cast<int>(std::min<std::size_t>(bytes.size(), 4096));
      const int r = libusb_bulk_transfer(handle_, ep_out_, const_cast<std::uint8_t*>(bytes.data()), len, &done,
                                         static_cast<unsigned>(options_.write_timeout.count()));
      if (done > 0) {
        bytes_written_ += static_cast<std::uint64_t>(done);
        bytes = bytes.subspan(static_cast<std::size_t>(done));
      }
      if (r == LIBUSB_ERROR_NO_DEVICE) {
        mark_disconnected();
        throw Error(description_ + ": disconnected");
      }
      if (r == LIBUSB_ERROR_TIMEOUT)
        throw Error(fmt::format("{}: write did not finish within {} ms (is the firmware running?)", description_,
                                options_.write_timeout.count()));
      if (r != 0) throw Error(description_ + ": write failed: " + usb_error_text(r));
    }
  }

  std::string description() const override { return description_; }
  TransportCounters counters() const override {
    TransportCounters c;
    c.bytes_read = bytes_read_;
    c.bytes_written = bytes_written_;
    c.bytes_dropped = ring_.bytes_dropped();
    c.reconnects = reconnects_;
    return c;
  }
  bool writable() const override { return true; }

 private:
  struct Transfer {
    libusb_transfer* transfer = nullptr;
    std::vector<std::uint8_t> buffer;
  };

  void open_device(const std::string& serial) {
    DeviceListGuard list(ctx_.get());
    const auto devices = list.devices();
    std::vector<Candidate> found = matching_devices(devices.data(), devices.size(), vid_, pid_);
    std::vector<Candidate> usable;
    int open_error = 0;
    for (const Candidate& c : found) {
      if (c.open_error != 0) {
        open_error = c.open_error;
        continue;
      }
      if (serial.empty() || c.serial == serial) usable.push_back(c);
    }
    const std::string id = hex_id(vid_, pid_);
    if (usable.empty()) {
      if (open_error == LIBUSB_ERROR_ACCESS)
        throw Error(fmt::format("usb {}: permission denied: install the udev rule 70-magtrack.rules (installed with "
                                "the library in lib/udev/rules.d; copy it to /etc/udev/rules.d) and re-plug, or run as root",
                                id));
      if (!serial.empty() && !found.empty())
        throw Error(fmt::format("usb {}: no device with serial {} (magtrack-cli list shows the attached ones)", id,
                                serial));
      if (open_error != 0) throw Error(fmt::format("usb {}: cannot open: {}", id, usb_error_text(open_error)));
      throw Error(fmt::format("no magtrack device found (usb {}): is it plugged in? see "
                              "packaging/udev/70-magtrack.rules",
                              id));
    }
    if (usable.size() > 1) {
      std::string serials;
      for (const Candidate& c : usable) serials += " " + c.serial;
      throw Error(fmt::format("usb {}: {} devices attached; choose one with usb:SERIAL:{}", id, usable.size(), serials));
    }
    const Candidate& c = usable.front();
    open_handle(c.device);
    serial_ = c.serial;
    description_ = fmt::format("usb {} serial {} (bus {})", id, serial_.empty() ? "?" : serial_, port_path(c.device));
  }

  void open_handle(libusb_device* dev) {
    libusb_device_handle* h = nullptr;
    if (const int r = libusb_open(dev, &h); r != 0) throw Error("usb: cannot open: " + usb_error_text(r));
    libusb_config_descriptor* cfg = nullptr;
    if (const int r = libusb_get_active_config_descriptor(dev, &cfg); r != 0) {
      libusb_close(h);
      throw Error("usb: cannot read the configuration: " + usb_error_text(r));
    }
    int comm = -1, data = -1;
    std::uint8_t in = 0, out = 0;
    for (std::uint8_t i = 0; i < cfg->bNumInterfaces; ++i) {
      const libusb_interface& itf = cfg->interface[i];
      for (int a = 0; a < itf.num_altsetting; ++a) {
        const libusb_interface_descriptor& alt = itf.altsetting[a];
        if (alt.bInterfaceClass == kClassComm && comm < 0) comm = alt.bInterfaceNumber;
        if (alt.bInterfaceClass != kClassData || data >= 0) continue;
        std::uint8_t ein = 0, eout = 0;
        for (std::uint8_t e = 0; e < alt.bNumEndpoints; ++e) {
          const libusb_endpoint_descriptor& ep = alt.endpoint[e];
          if ((ep.bmAttributes & 0x3) != LIBUSB_TRANSFER_TYPE_BULK) continue;
          if ((ep.bEndpointAddress & LIBUSB_ENDPOINT_IN) != 0) ein = ep.bEndpointAddress;
          else eout = ep.bEndpointAddress;
        }
        if (ein != 0 && eout != 0) {
          data = alt.bInterfaceNumber;
          in = ein;
          out = eout;
        }
      }
    }
    libusb_free_config_descriptor(cfg);
    if (data < 0) {
      libusb_close(h);
      throw Error("usb: the device has no CDC data interface (class 0x0A with bulk IN and OUT): is it running the "
                  "magtrack firmware?");
    }
    handle_ = h;
    ep_in_ = in;
    ep_out_ = out;
    interfaces_.clear();
    if (comm >= 0) interfaces_.push_back(Claimed{comm, false});
    interfaces_.push_back(Claimed{data, false});
    for (Claimed& itf : interfaces_) {
      if (libusb_kernel_driver_active(h, itf.number) == 1) {
        const int r = libusb_detach_kernel_driver(h, itf.number);
        if (r != 0 && r != LIBUSB_ERROR_NOT_FOUND) {
          release_handle();
          throw Error(fmt::format("usb: cannot detach the kernel driver from interface {}: {}", itf.number,
                                  usb_error_text(r)));
        }
        itf.reattach = r == 0;
      }
      if (const int r = libusb_claim_interface(h, itf.number); r != 0) {
        release_handle();
        throw Error(fmt::format("usb: cannot claim interface {}: {}{}", itf.number, usb_error_text(r),
                                r == LIBUSB_ERROR_BUSY ? " (another program has the device open)" : ""));
      }
      itf.claimed = true;
    }
    // wIndex: the communication interface (the data interface's number minus one when it has none).
    const auto control_itf = static_cast<std::uint16_t>(comm >= 0 ? comm : (data > 0 ? data - 1 : 0));
    const int r = libusb_control_transfer(h, kClassInterfaceOut,
                                          kSetControlLineState, kLineDtr | kLineRts, control_itf, nullptr, 0, 1000);
    if (r < 0) {
      release_handle();
      throw Error("usb: SET_CONTROL_LINE_STATE (DTR) failed: " + usb_error_text(r));
    }
    disconnected_.store(false);
    start_reader();
  }

  void start_reader() {
    stopping_.store(false);
    transfers_.clear();
    transfers_.resize(options_.transfers);
    for (Transfer& t : transfers_) {
      t.buffer.resize(options_.transfer_bytes);
      t.transfer = libusb_alloc_transfer(0);
      if (t.transfer == nullptr) throw Error("usb: out of memory for transfers");
      libusb_fill_bulk_transfer(t.transfer, handle_, ep_in_, t.buffer.data(), static_cast<int>(t.buffer.size()),
                                &UsbTransport::on_transfer, this, 0);
      if (libusb_submit_transfer(t.transfer) == 0) ++in_flight_;
    }
    if (in_flight_ == 0) mark_disconnected();
    reader_ = std::thread([this] { reader_loop(); });
  }

  void reader_loop() {
    while (!(stopping_.load() && in_flight_ == 0)) {
      timeval tv{0, 100000};
      const int r = libusb_handle_events_timeout_completed(ctx_.get(), &tv, nullptr);
      if (r != 0 && r != LIBUSB_ERROR_INTERRUPTED && stopping_.load()) break;
    }
  }

  static void LIBUSB_CALL on_transfer(libusb_transfer* t) {
    auto* self = static_cast<UsbTransport*>(t->user_data);
    self->handle_transfer(t);
  }

  void handle_transfer(libusb_transfer* t) {
    switch (t->status) {
      case LIBUSB_TRANSFER_COMPLETED:
        if (t->actual_length > 0)
          (void)ring_.push(std::span<const std::uint8_t>(t->buffer, static_cast<std::size_t>(t->actual_length)),
                           steady_now_ns());
        break;
      case LIBUSB_TRANSFER_TIMED_OUT:
      case LIBUSB_TRANSFER_OVERFLOW:  // babble: the packet's bytes are lost; the decoder will see the gap
        break;
      case LIBUSB_TRANSFER_CANCELLED:
        --in_flight_;
        return;
      case LIBUSB_TRANSFER_NO_DEVICE:
      case LIBUSB_TRANSFER_ERROR:
      case LIBUSB_TRANSFER_STALL:
      default:
        --in_flight_;
        mark_disconnected();
        return;
    }
    if (stopping_.load() || libusb_submit_transfer(t) != 0) {
      --in_flight_;
      if (!stopping_.load()) mark_disconnected();
    }
  }

  void mark_disconnected() {
    disconnected_.store(true, std::memory_order_release);
    ring_.notify();
  }

  void stop_reader() {
    if (!reader_.joinable()) return;
    stopping_.store(true);
    for (Transfer& t : transfers_) (void)libusb_cancel_transfer(t.transfer);
    reader_.join();
    for (Transfer& t : transfers_) libusb_free_transfer(t.transfer);
    transfers_.clear();
  }

  void release_handle() {
    if (handle_ == nullptr) return;
    for (const Claimed& itf : interfaces_) {
      if (itf.claimed) (void)libusb_release_interface(handle_, itf.number);
      if (itf.reattach) (void)libusb_attach_kernel_driver(handle_, itf.number);
    }
    interfaces_.clear();
    libusb_close(handle_);
    handle_ = nullptr;
  }

  void close_device() {
    std::lock_guard<std::mutex> lock(handle_mutex_);
    if (handle_ != nullptr && !disconnected_.load()) {
      // Drop DTR, as closing a tty does: the firmware stops sending.
      const std::uint16_t itf = interfaces_.empty() ? 0 : static_cast<std::uint16_t>(interfaces_.front().number);
      (void)libusb_control_transfer(handle_, kClassInterfaceOut,
                                    kSetControlLineState, 0, itf, nullptr, 0, 200);
    }
    stop_reader();
    release_handle();
  }

  void try_reconnect(std::chrono::microseconds timeout) {
    const auto now = std::chrono::steady_clock::now();
    if (now < next_reconnect_) {
      std::this_thread::sleep_for(std::min<std::chrono::steady_clock::duration>(next_reconnect_ - now, timeout));
      return;
    }
    next_reconnect_ = now + options_.reconnect_poll;
    close_device();
    try {
      std::lock_guard<std::mutex> lock(handle_mutex_);
      open_device(serial_.empty() ? wanted_serial_ : serial_);
      ++reconnects_;
    } catch (const Error&) {
      // Not back yet (or not openable yet: udev may still be applying the rule); try again later.
    }
  }

  struct Claimed {
    int number = 0;
    bool reattach = false;
    bool claimed = false;
  };

  UsbContext ctx_;
  std::uint16_t vid_, pid_;
  std::string wanted_serial_;
  std::string serial_;
  UsbOptions options_;
  ChunkRing ring_;
  std::string description_;
  std::mutex handle_mutex_;
  libusb_device_handle* handle_ = nullptr;
  std::uint8_t ep_in_ = 0, ep_out_ = 0;
  std::vector<Claimed> interfaces_;
  std::vector<Transfer> transfers_;
  std::thread reader_;
  std::atomic<bool> stopping_{false};
  std::atomic<bool> disconnected_{false};
  std::atomic<int> in_flight_{0};  // callbacks also run in a thread doing a synchronous write
  std::uint64_t bytes_read_ = 0, bytes_written_ = 0, reconnects_ = 0;
  std::chrono::steady_clock::time_point next_reconnect_{};
};

}  // namespace

std::unique_ptr<Transport> open_usb(std::uint16_t vid, std::uint16_t pid, const std::string& serial,
                                    const UsbOptions& options) {
  return std::make_unique<UsbTransport>(vid, pid, serial, options);
}

namespace detail {

void list_usb_devices(std::uint16_t vid, std::uint16_t pid, DeviceList& out) {
  try {
    UsbContext ctx;
    DeviceListGuard list(ctx.get());
    const auto devices = list.devices();
    for (const Candidate& c : matching_devices(devices.data(), devices.size(), vid, pid)) {
      DeviceEntry e;
      e.kind = DeviceEntry::Kind::kUsb;
      e.vid = vid;
      e.pid = pid;
      e.serial = c.serial;
      e.product = c.product;
      e.bus = libusb_get_bus_number(c.device);
      e.port_path = port_path(c.device);
      e.spec = c.serial.empty() ? "usb:" + hex_id(vid, pid) : "usb:" + c.serial;
      if (c.open_error == LIBUSB_ERROR_ACCESS) e.note = "no permission to open it (see packaging/udev/70-magtrack.rules)";
      else if (c.open_error != 0) e.note = "cannot open it: " + usb_error_text(c.open_error);
      out.devices.push_back(std::move(e));
    }
  } catch (const Error& e) {
    out.usb_error = e.what();
  }
}

}  // namespace detail
}  // namespace magtrack
