// The libusb DfuDevice (magtrack/dfu.hpp): the DFU interface (class 0xFE, subclass 0x01) of a device
// with the given ids, alternate setting 0 (on the STM32 ROM bootloader: the internal flash), its
// interface string (the DfuSe layout) and the DFU functional descriptor's wTransferSize.
//
// Not run on hardware in this tree's tests (no device attached): see docs/devices.md.
#include <libusb.h>

#include <fmt/core.h>

#include <array>
#include <thread>

#include "magtrack/dfu.hpp"

namespace magtrack {
namespace {

constexpr std::uint8_t kClassApplication = 0xFE;
constexpr std::uint8_t kSubclassDfu = 0x01;
constexpr std::uint8_t kDfuFunctionalDescriptor = 0x21;
constexpr std::uint8_t kClassInterfaceOut = 0x21;  // host to device, class, interface
constexpr std::uint8_t kClassInterfaceIn = 0xA1;
constexpr unsigned kTransferTimeoutMs = 5000;

std::string usb_text(int code) { return libusb_strerror(static_cast<libusb_error>(code)); }

DfuTransferError transfer_error(int code, std::string_view what) {
  const auto kind = code == LIBUSB_ERROR_PIPE        ? DfuTransferError::Kind::kStalled
                    : code == LIBUSB_ERROR_NO_DEVICE ? DfuTransferError::Kind::kGone
                                                     : DfuTransferError::Kind::kFailed;
  return DfuTransferError(kind, fmt::format("usb: {}: {}", what, usb_text(code)));
}

struct DfuInterface {
  int number = -1;
  std::uint8_t string_index = 0;
  std::size_t transfer_size = 0;
};

// The first DFU interface's alternate setting 0 and its functional descriptor.
DfuInterface find_dfu_interface(libusb_device* dev) {
  libusb_config_descriptor* config = nullptr;
  const int r = libusb_get_active_config_descriptor(dev, &config);
  if (r < 0) throw Error("usb: cannot read the DFU device's configuration: " + usb_text(r), ErrorKind::kUnavailable);
  DfuInterface found;
  for (int i = 0; i < config->bNumInterfaces && found.number < 0; ++i) {
    const libusb_interface& itf = config->interface[i];
    if (itf.num_altsetting < 1) continue;
    const libusb_interface_descriptor& alt = itf.altsetting[0];
    if (alt.bInterfaceClass != kClassApplication || alt.bInterfaceSubClass != kSubclassDfu) continue;
    found.number = alt.bInterfaceNumber;
    found.string_index = alt.iInterface;
    // The functional descriptor follows the interface descriptor (bLength, 0x21, bmAttributes,
    // wDetachTimeOut, wTransferSize, bcdDFUVersion).
    for (int off = 0; off + 7 <= alt.extra_length; off += alt.extra[off]) {
      if (alt.extra[off] < 7) break;
      if (alt.extra[off + 1] == kDfuFunctionalDescriptor)
        found.transfer_size = static_cast<std::size_t>(alt.extra[off + 5] | (alt.extra[off + 6] << 8));
    }
  }
  libusb_free_config_descriptor(config);
  if (found.number < 0) throw Error("usb: the device has no DFU interface", ErrorKind::kUnavailable);
  if (found.transfer_size == 0) throw Error("usb: the DFU interface has no functional descriptor (wTransferSize)", ErrorKind::kUnavailable);
  return found;
}

class UsbDfuDevice final : public DfuDevice {
 public:
  UsbDfuDevice(libusb_context* ctx, libusb_device_handle* handle, DfuInterface itf, std::string alt_name)
      : ctx_(ctx), handle_(handle), itf_(itf), alt_name_(std::move(alt_name)) {}
  ~UsbDfuDevice() override {
    libusb_release_interface(handle_, itf_.number);
    libusb_close(handle_);
    libusb_exit(ctx_);
  }
  UsbDfuDevice(const UsbDfuDevice&) = delete;
  UsbDfuDevice& operator=(const UsbDfuDevice&) = delete;

  void control_out(DfuRequest request, std::uint16_t value, std::span<const std::uint8_t> data) override {
    // libusb takes a non-const buffer for both directions; an OUT transfer only reads it.
    std::vector<std::uint8_t> copy(data.begin(), data.end());
    const int r = libusb_control_transfer(handle_, kClassInterfaceOut, static_cast<std::uint8_t>(request), value,
                                          static_cast<std::uint16_t>(itf_.number), copy.data(),
                                          static_cast<std::uint16_t>(copy.size()), kTransferTimeoutMs);
    if (r < 0) throw transfer_error(r, fmt::format("DFU request {}", static_cast<int>(request)));
  }
  std::size_t control_in(DfuRequest request, std::uint16_t value, std::span<std::uint8_t> data) override {
    const int r = libusb_control_transfer(handle_, kClassInterfaceIn, static_cast<std::uint8_t>(request), value,
                                          static_cast<std::uint16_t>(itf_.number), data.data(),
                                          static_cast<std::uint16_t>(data.size()), kTransferTimeoutMs);
    if (r < 0) throw transfer_error(r, fmt::format("DFU request {}", static_cast<int>(request)));
    return static_cast<std::size_t>(r);
  }
  std::string alt_name() const override { return alt_name_; }
  std::size_t transfer_size() const override { return itf_.transfer_size; }
  void wait(std::chrono::milliseconds duration) override { std::this_thread::sleep_for(duration); }

 private:
  libusb_context* ctx_;
  libusb_device_handle* handle_;
  DfuInterface itf_;
  std::string alt_name_;
};

// The attached devices with these ids (referenced; the caller unrefs).
std::vector<libusb_device*> matching_devices(libusb_context* ctx, std::uint16_t vid, std::uint16_t pid) {
  libusb_device** list = nullptr;
  const ssize_t n = libusb_get_device_list(ctx, &list);
  if (n < 0) throw Error("usb: cannot list devices: " + usb_text(static_cast<int>(n)), ErrorKind::kUnavailable);
  std::vector<libusb_device*> out;
  for (ssize_t i = 0; i < n; ++i) {
    libusb_device_descriptor d{};
    if (libusb_get_device_descriptor(list[i], &d) == 0 && d.idVendor == vid && d.idProduct == pid)
      out.push_back(libusb_ref_device(list[i]));
  }
  libusb_free_device_list(list, 1);
  return out;
}

void unref_all(std::vector<libusb_device*>& devices) {
  for (libusb_device* d : devices) libusb_unref_device(d);
  devices.clear();
}

libusb_context* new_context() {
  libusb_context* ctx = nullptr;
  const int r = libusb_init(&ctx);
  if (r < 0) throw Error("usb: cannot initialise libusb: " + usb_text(r), ErrorKind::kUnavailable);
  return ctx;
}

std::unique_ptr<DfuDevice> open_one(libusb_context* ctx, libusb_device* dev) {
  const DfuInterface itf = find_dfu_interface(dev);
  libusb_device_handle* h = nullptr;
  int r = libusb_open(dev, &h);
  if (r < 0)
    throw Error("usb: cannot open the DFU device: " + usb_text(r) +
                    (r == LIBUSB_ERROR_ACCESS ? " (see packaging/udev/70-magtrack.rules)" : ""),
                ErrorKind::kUnavailable);
  std::array<unsigned char, 256> text{};
  const int len = itf.string_index == 0 ? 0 : libusb_get_string_descriptor_ascii(h, itf.string_index, text.data(), static_cast<int>(text.size()));
  r = libusb_claim_interface(h, itf.number);
  if (r == 0) r = libusb_set_interface_alt_setting(h, itf.number, 0);
  if (r < 0 || len <= 0) {
    libusb_close(h);
    throw Error(r < 0 ? "usb: cannot claim the DFU interface: " + usb_text(r)
                      : std::string("usb: cannot read the DFU interface's name (its DfuSe memory layout)"),
                ErrorKind::kUnavailable);
  }
  return std::make_unique<UsbDfuDevice>(ctx, h, itf, std::string(reinterpret_cast<const char*>(text.data()), static_cast<std::size_t>(len)));
}

}  // namespace

std::size_t count_dfu_devices(std::uint16_t vid, std::uint16_t pid) {
  libusb_context* ctx = new_context();
  std::vector<libusb_device*> devices;
  try {
    devices = matching_devices(ctx, vid, pid);
  } catch (...) {
    libusb_exit(ctx);
    throw;
  }
  const std::size_t n = devices.size();
  unref_all(devices);
  libusb_exit(ctx);
  return n;
}

std::unique_ptr<DfuDevice> open_dfu_device(std::chrono::milliseconds wait, std::uint16_t vid, std::uint16_t pid) {
  libusb_context* ctx = new_context();
  const auto deadline = std::chrono::steady_clock::now() + wait;
  std::vector<libusb_device*> devices;
  try {
    for (;;) {
      devices = matching_devices(ctx, vid, pid);
      if (!devices.empty() || std::chrono::steady_clock::now() >= deadline) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    if (devices.empty())
      throw Error(fmt::format("usb: no DFU device {:04x}:{:04x} appeared within {} ms", vid, pid, wait.count()),
                  ErrorKind::kUnavailable);
    if (devices.size() > 1)
      throw Error(fmt::format("usb: {} DFU devices {:04x}:{:04x} are attached: unplug all but the one to update",
                              devices.size(), vid, pid),
                  ErrorKind::kUnavailable);
    std::unique_ptr<DfuDevice> d = open_one(ctx, devices.front());
    unref_all(devices);
    return d;  // owns ctx now
  } catch (...) {
    unref_all(devices);
    libusb_exit(ctx);
    throw;
  }
}

}  // namespace magtrack
