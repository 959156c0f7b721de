// Field updates of the board's firmware over USB DFU (magtrack-cli update, docs/devices.md "Firmware
// update").
//
// The board's `dfu` command restarts it into the STM32F405's ROM bootloader (AN2606), a USB DFU device
// 0483:df11 that speaks DfuSe 1.1a, ST's extension of DFU 1.1 (AN3156; UM0391): DNLOAD block 0 carries
// commands (0x21 set the address pointer, 0x41 erase the sector holding an address), DNLOAD blocks
// n >= 2 write wTransferSize bytes at pointer + (n - 2) * wTransferSize, UPLOAD blocks n >= 2 read them
// back, and a zero-length DNLOAD manifests: the bootloader jumps to the address pointer. Every DNLOAD is
// followed by GETSTATUS polls, each after the bwPollTimeout the previous one asked for, until the
// device is idle again (or reports an error, which is cleared and reported).
//
// The client sees the device through DfuDevice only (DFU class requests on the one interface, its
// memory-layout string and wTransferSize), so the protocol is tested against a simulated DfuSe device
// (tests/support/fake_dfuse_device.hpp). open_dfu_device() is the libusb one; it has not run on a board
// in this tree's tests (no device attached), as docs/devices.md says.
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/export.hpp"

namespace magtrack {

// The MCU an image must be built for: the STM32F405RG of the board (RM0090 memory map).
struct FirmwareTarget {
  std::uint32_t flash_base = 0x0800'0000;
  std::uint32_t flash_bytes = 1024 * 1024;
  std::uint32_t sram_base = 0x2000'0000;  // SRAM1 + SRAM2, contiguous
  std::uint32_t sram_bytes = 128 * 1024;
  std::uint32_t ccm_base = 0x1000'0000;   // core-coupled RAM (a stack may live there too)
  std::uint32_t ccm_bytes = 64 * 1024;
  std::uint32_t vector_entries = 16 + 82;  // initial SP, 15 core exceptions, 82 interrupts
};

// A raw binary image (objcopy -O binary) that passed check_firmware_image.
struct FirmwareImage {
  std::vector<std::uint8_t> bytes;
  std::uint32_t initial_sp = 0;
  std::uint32_t reset_vector = 0;  // with the Thumb bit
};

// Refuses (Error, naming `name` and what is wrong) anything that is not a firmware image for `target`:
// empty, larger than the flash, shorter than the vector table, an ELF or Intel HEX file, an initial
// stack pointer outside SRAM/CCM or not word-aligned, a reset vector (or any other non-zero vector)
// without the Thumb bit or outside the image.
MAGTRACK_EXPORT FirmwareImage check_firmware_image(std::vector<std::uint8_t> bytes, std::string_view name,
                                                   const FirmwareTarget& target = {});
// The same for a file (a regular file of at most the flash size; files.hpp's read_regular_file).
MAGTRACK_EXPORT FirmwareImage read_firmware_image(const std::filesystem::path& path, const FirmwareTarget& target = {});

// One sector of a DfuSe memory layout.
struct DfuSector {
  std::uint32_t address = 0;
  std::uint32_t bytes = 0;
  bool readable = false;
  bool erasable = false;
  bool writable = false;
};
struct DfuMemoryLayout {
  std::string name;                 // "Internal Flash"
  std::vector<DfuSector> sectors;   // in address order
  // The sector holding `address`, or nullptr.
  const DfuSector* sector_at(std::uint32_t address) const;
};
// Parses the interface string of a DfuSe alternate setting, e.g. the F405's
// "@Internal Flash  /0x08000000/04*016Kg,01*064Kg,07*128Kg" (count * size, unit B/K/M or space,
// then a-g: bit 0 readable, bit 1 erasable, bit 2 writable of (letter - 'a' + 1)). Error when malformed.
MAGTRACK_EXPORT DfuMemoryLayout parse_dfuse_layout(std::string_view alt_name);

// DFU 1.1 class requests (bRequest) and states.
enum class DfuRequest : std::uint8_t { kDetach = 0, kDnload = 1, kUpload = 2, kGetStatus = 3, kClrStatus = 4, kGetState = 5, kAbort = 6 };
enum class DfuState : std::uint8_t {
  kAppIdle = 0, kAppDetach = 1, kIdle = 2, kDnloadSync = 3, kDnBusy = 4, kDnloadIdle = 5, kManifestSync = 6,
  kManifest = 7, kManifestWaitReset = 8, kUploadIdle = 9, kError = 10
};
// The DFU 1.1 bStatus codes' names ("errWRITE", ...), and the states' ("dfuDNBUSY", ...).
MAGTRACK_EXPORT std::string dfu_status_name(std::uint8_t status);
MAGTRACK_EXPORT std::string dfu_state_name(std::uint8_t state);

// A failed USB transfer to the DFU device. kStalled: the device refused the request (it then reports
// why in GETSTATUS); kGone: the device is no longer there (unplugged, or reset); kFailed: anything else.
class MAGTRACK_EXPORT DfuTransferError : public Error {
 public:
  enum class Kind { kStalled, kGone, kFailed };
  DfuTransferError(Kind kind, const std::string& what) : Error(what, ErrorKind::kUnavailable), kind_(kind) {}
  Kind transfer_kind() const noexcept { return kind_; }

 private:
  Kind kind_;
};

// The narrow USB interface the client uses: class requests to the DFU interface (bmRequestType 0x21
// out, 0xA1 in; wIndex the interface), its DfuSe layout string and wTransferSize. Transfers throw
// DfuTransferError.
class MAGTRACK_EXPORT DfuDevice {
 public:
  virtual ~DfuDevice();
  virtual void control_out(DfuRequest request, std::uint16_t value, std::span<const std::uint8_t> data) = 0;
  // Returns the number of bytes the device sent (<= data.size()).
  virtual std::size_t control_in(DfuRequest request, std::uint16_t value, std::span<std::uint8_t> data) = 0;
  virtual std::string alt_name() const = 0;
  virtual std::size_t transfer_size() const = 0;
  // Waits bwPollTimeout (a real sleep on hardware; the test device advances its own clock).
  virtual void wait(std::chrono::milliseconds duration) = 0;

 protected:
  DfuDevice() = default;
  DfuDevice(const DfuDevice&) = default;
  DfuDevice& operator=(const DfuDevice&) = default;
};

enum class DfuPhase { kErase, kWrite, kVerify };
MAGTRACK_EXPORT const char* dfu_phase_name(DfuPhase phase);  // "erase", "write", "verify"
// done/total in sectors (erase) or bytes (write, verify).
using DfuProgress = std::function<void(DfuPhase phase, std::size_t done, std::size_t total)>;

struct DfuFlashOptions {
  // Longest a single erase or write may keep the device busy (the sum of its bwPollTimeouts; RM0090
  // gives up to 4 s for a 128 KB sector erase at x8 parallelism, 2 s at x32).
  std::chrono::milliseconds max_busy{10'000};
  std::size_t max_polls = 10'000;  // GETSTATUS polls per operation
  bool verify = true;
};
struct DfuFlashReport {
  std::size_t sectors_erased = 0;
  std::size_t blocks_written = 0;
  std::size_t bytes_verified = 0;
  std::chrono::milliseconds busy{0};  // the sum of the device's bwPollTimeouts
};

// Erases the sectors the image covers, writes it at target.flash_base and reads it back (with
// options.verify). Errors (all Error): the layout has no writable sector there; the device reports an
// error status (its name, the operation and the address); the read-back differs (the first differing
// address, both bytes); the device disappears (which operation, how far it got).
MAGTRACK_EXPORT DfuFlashReport dfu_flash(DfuDevice& device, const FirmwareImage& image, const DfuProgress& progress = {},
                                         const DfuFlashOptions& options = {}, const FirmwareTarget& target = {});
// Starts the firmware at `address` (DfuSe "leave": set the pointer, zero-length DNLOAD, GETSTATUS);
// the device resets and disappears, which is success here.
MAGTRACK_EXPORT void dfu_leave(DfuDevice& device, std::uint32_t address = 0x0800'0000);

// The STM32 ROM bootloader's USB ids (AN2606).
inline constexpr std::uint16_t kStm32DfuVid = 0x0483;
inline constexpr std::uint16_t kStm32DfuPid = 0xdf11;
// The attached DfuSe devices with these ids (libusb), e.g. to tell whether a board is already in its
// bootloader; a libusb failure is an Error.
MAGTRACK_EXPORT std::size_t count_dfu_devices(std::uint16_t vid = kStm32DfuVid, std::uint16_t pid = kStm32DfuPid);
// Opens the one attached device with these ids (its DFU interface, alternate setting 0, the internal
// flash), waiting up to `wait` for it to appear. Error when none appears, or more than one is attached.
MAGTRACK_EXPORT std::unique_ptr<DfuDevice> open_dfu_device(std::chrono::milliseconds wait, std::uint16_t vid = kStm32DfuVid,
                                                           std::uint16_t pid = kStm32DfuPid);

}  // namespace magtrack
