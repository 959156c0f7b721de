// Firmware image checks and the DfuSe 1.1a download protocol (magtrack/dfu.hpp).
#include "magtrack/dfu.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <cstring>

#include "magtrack/files.hpp"

namespace magtrack {

DfuDevice::~DfuDevice() = default;

// ---- the image --------------------------------------------------------------------------------------
namespace {

std::uint32_t word_at(const std::vector<std::uint8_t>& bytes, std::size_t index) {
  std::uint32_t w = 0;
  for (std::size_t b = 0; b < 4; ++b) w |= static_cast<std::uint32_t>(bytes[index * 4 + b]) << (8 * b);
  return w;
}

bool in_region(std::uint32_t address, std::uint32_t base, std::uint32_t bytes) {
  return address >= base && address - base < bytes;
}

// A stack pointer is the top of its stack: one past the end of the region is valid, its base is not.
bool stack_top_in(std::uint32_t sp, std::uint32_t base, std::uint32_t bytes) {
  return sp > base && sp - base <= bytes;
}

void refuse_other_formats(const std::vector<std::uint8_t>& bytes, std::string_view name) {
  if (bytes.size() >= 4 && bytes[0] == 0x7F && bytes[1] == 'E' && bytes[2] == 'L' && bytes[3] == 'F')
    throw Error(fmt::format("{}: an ELF file, not a raw image: pass the .bin (objcopy -O binary; the build writes "
                            "magtrack-fw.bin beside magtrack-fw.elf)", name));
  if (!bytes.empty() && bytes[0] == ':' &&
      std::all_of(bytes.begin(), bytes.begin() + static_cast<std::ptrdiff_t>(std::min<std::size_t>(bytes.size(), 64)),
                  [](std::uint8_t c) { return c == ':' || c == '\r' || c == '\n' || std::isxdigit(c) != 0; }))
    throw Error(fmt::format("{}: an Intel HEX file, not a raw image: pass the .bin (magtrack-fw.bin)", name));
}

}  // namespace

FirmwareImage check_firmware_image(std::vector<std::uint8_t> bytes, std::string_view name, const FirmwareTarget& target) {
  if (bytes.empty()) throw Error(fmt::format("{}: empty file, not a firmware image", name));
  refuse_other_formats(bytes, name);
  if (bytes.size() > target.flash_bytes)
    throw Error(fmt::format("{}: {} bytes do not fit the {} KB flash: not a firmware image for this board", name,
                            bytes.size(), target.flash_bytes / 1024));
  const std::size_t table_bytes = std::size_t{target.vector_entries} * 4;
  if (bytes.size() < table_bytes)
    throw Error(fmt::format("{}: {} bytes, shorter than the {}-byte vector table: not a firmware image", name,
                            bytes.size(), table_bytes));
  FirmwareImage image;
  image.initial_sp = word_at(bytes, 0);
  image.reset_vector = word_at(bytes, 1);
  const bool sp_in_ram = stack_top_in(image.initial_sp, target.sram_base, target.sram_bytes) ||
                         stack_top_in(image.initial_sp, target.ccm_base, target.ccm_bytes);
  if (!sp_in_ram || image.initial_sp % 4 != 0)
    throw Error(fmt::format("{}: initial stack pointer 0x{:08X} is not a word-aligned top of SRAM (0x{:08X}..0x{:08X}) "
                            "or CCM: not a firmware image for this board",
                            name, image.initial_sp, target.sram_base, target.sram_base + target.sram_bytes));
  // Every handler, the reset vector first, is Thumb code inside the image (0: an unused entry).
  const auto image_end = static_cast<std::uint32_t>(target.flash_base + bytes.size());
  for (std::uint32_t i = 1; i < target.vector_entries; ++i) {
    const std::uint32_t v = word_at(bytes, i);
    if (v == 0 && i != 1) continue;
    const std::uint32_t code = v & ~1u;
    const bool ok = (v & 1u) != 0 && code >= target.flash_base + table_bytes && code < image_end;
    if (!ok)
      throw Error(fmt::format("{}: {} 0x{:08X} is not {} inside the image (0x{:08X}..0x{:08X}): not a firmware image "
                              "for this board (built for another address or MCU?)",
                              name, i == 1 ? std::string("reset vector") : fmt::format("vector {}", i), v,
                              (v & 1u) != 0 ? "an address" : "a Thumb address", target.flash_base, image_end));
  }
  image.bytes = std::move(bytes);
  return image;
}

FirmwareImage read_firmware_image(const std::filesystem::path& path, const FirmwareTarget& target) {
  const std::string text = read_regular_file(path, std::uint64_t{target.flash_bytes} + 1, "firmware image");
  return check_firmware_image(std::vector<std::uint8_t>(text.begin(), text.end()), path.string(), target);
}

// ---- the DfuSe memory layout ------------------------------------------------------------------------

const DfuSector* DfuMemoryLayout::sector_at(std::uint32_t address) const {
  for (const DfuSector& s : sectors)
    if (in_region(address, s.address, s.bytes)) return &s;
  return nullptr;
}

namespace {

std::uint64_t parse_number(std::string_view& text, int base, std::string_view whole) {
  std::uint64_t value = 0;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value, base);
  if (ec != std::errc{} || end == text.data())
    throw Error(fmt::format("DfuSe layout '{}': a number expected at '{}'", whole, text));
  text.remove_prefix(static_cast<std::size_t>(end - text.data()));
  return value;
}

// "04*016Kg": count, '*', size, unit, type letter.
void parse_sector_group(std::string_view group, std::uint64_t& address, DfuMemoryLayout& out, std::string_view whole) {
  std::string_view t = group;
  const std::uint64_t count = parse_number(t, 10, whole);
  if (t.empty() || t.front() != '*') throw Error(fmt::format("DfuSe layout '{}': '*' expected in '{}'", whole, group));
  t.remove_prefix(1);
  std::uint64_t size = parse_number(t, 10, whole);
  if (t.size() != 2) throw Error(fmt::format("DfuSe layout '{}': unit and type expected after '{}'", whole, group));
  switch (t[0]) {
    case 'B': case ' ': break;
    case 'K': size *= 1024; break;
    case 'M': size *= 1024 * 1024; break;
    default: throw Error(fmt::format("DfuSe layout '{}': unit '{}' is not B, K or M", whole, t[0]));
  }
  if (t[1] < 'a' || t[1] > 'g') throw Error(fmt::format("DfuSe layout '{}': type '{}' is not a..g", whole, t[1]));
  const unsigned type = static_cast<unsigned>(t[1] - 'a' + 1);
  if (count == 0 || count > 4096 || size == 0 || address + count * size > 0x1'0000'0000ULL)
    throw Error(fmt::format("DfuSe layout '{}': '{}' is outside the 32-bit address space", whole, group));
  for (std::uint64_t i = 0; i < count; ++i) {
    out.sectors.push_back({static_cast<std::uint32_t>(address), static_cast<std::uint32_t>(size), (type & 1u) != 0,
                           (type & 2u) != 0, (type & 4u) != 0});
    address += size;
  }
}

std::vector<std::string_view> split(std::string_view text, char sep) {
  std::vector<std::string_view> parts;
  for (std::size_t start = 0;;) {
    const std::size_t end = text.find(sep, start);
    parts.push_back(text.substr(start, end == std::string_view::npos ? std::string_view::npos : end - start));
    if (end == std::string_view::npos) return parts;
    start = end + 1;
  }
}

}  // namespace

DfuMemoryLayout parse_dfuse_layout(std::string_view alt_name) {
  if (alt_name.empty() || alt_name.front() != '@')
    throw Error(fmt::format("DfuSe layout '{}': does not start with '@' (not a DfuSe memory interface)", alt_name));
  const std::vector<std::string_view> parts = split(alt_name.substr(1), '/');
  if (parts.size() < 3 || parts.size() % 2 == 0)
    throw Error(fmt::format("DfuSe layout '{}': expected @name/0xADDRESS/SECTORS[/0xADDRESS/SECTORS...]", alt_name));
  DfuMemoryLayout layout;
  layout.name = std::string(parts[0]);
  while (!layout.name.empty() && layout.name.back() == ' ') layout.name.pop_back();
  for (std::size_t p = 1; p + 1 < parts.size(); p += 2) {
    std::string_view a = parts[p];
    if (a.size() < 3 || a[0] != '0' || (a[1] != 'x' && a[1] != 'X'))
      throw Error(fmt::format("DfuSe layout '{}': address '{}' is not 0x...", alt_name, a));
    a.remove_prefix(2);
    std::uint64_t address = parse_number(a, 16, alt_name);
    if (!a.empty() || address > 0xFFFF'FFFFULL)
      throw Error(fmt::format("DfuSe layout '{}': address '{}' is not a 32-bit hex number", alt_name, parts[p]));
    for (std::string_view group : split(parts[p + 1], ',')) parse_sector_group(group, address, layout, alt_name);
  }
  return layout;
}

// ---- names ------------------------------------------------------------------------------------------

std::string dfu_status_name(std::uint8_t status) {
  static constexpr std::array<const char*, 16> kNames{
      "OK",        "errTARGET", "errFILE",   "errWRITE",   "errERASE",    "errCHECK_ERASED", "errPROG",      "errVERIFY",
      "errADDRESS", "errNOTDONE", "errFIRMWARE", "errVENDOR", "errUSBR", "errPOR",          "errUNKNOWN", "errSTALLEDPKT"};
  return status < kNames.size() ? kNames[status] : fmt::format("status {}", status);
}

std::string dfu_state_name(std::uint8_t state) {
  static constexpr std::array<const char*, 11> kNames{
      "appIDLE",         "appDETACH",     "dfuIDLE", "dfuDNLOAD-SYNC",         "dfuDNBUSY",    "dfuDNLOAD-IDLE",
      "dfuMANIFEST-SYNC", "dfuMANIFEST", "dfuMANIFEST-WAIT-RESET", "dfuUPLOAD-IDLE", "dfuERROR"};
  return state < kNames.size() ? kNames[state] : fmt::format("state {}", state);
}

const char* dfu_phase_name(DfuPhase phase) {
  switch (phase) {
    case DfuPhase::kErase: return "erase";
    case DfuPhase::kWrite: return "write";
    case DfuPhase::kVerify: return "verify";
  }
  return "?";
}

// ---- the protocol -----------------------------------------------------------------------------------
namespace {

constexpr std::uint8_t kCmdSetAddress = 0x21;
constexpr std::uint8_t kCmdErase = 0x41;
constexpr std::uint8_t kStatusOk = 0;

struct Status {
  std::uint8_t status = 0;
  std::chrono::milliseconds poll{0};
  std::uint8_t state = 0;
};

// One DfuSe session: GETSTATUS polling with bounds, error recovery, and messages that say where.
class DfuSession {
 public:
  DfuSession(DfuDevice& device, const DfuFlashOptions& options) : dev_(device), opt_(options) {}

  Status get_status() {
    std::array<std::uint8_t, 6> r{};
    const std::size_t n = dev_.control_in(DfuRequest::kGetStatus, 0, r);
    if (n != r.size()) throw Error(fmt::format("DFU: GETSTATUS returned {} bytes, not 6", n), ErrorKind::kUnavailable);
    return {r[0], std::chrono::milliseconds(r[1] | (r[2] << 8) | (r[3] << 16)), r[4]};
  }

  // Leaves an error or a half-done transfer behind: dfuIDLE, or an Error.
  void to_idle(const std::string& what) {
    try {
      Status s = get_status();
      if (s.state == static_cast<std::uint8_t>(DfuState::kError)) {
        dev_.control_out(DfuRequest::kClrStatus, 0, {});
        s = get_status();
      }
      if (s.state != static_cast<std::uint8_t>(DfuState::kIdle)) {
        dev_.control_out(DfuRequest::kAbort, 0, {});
        s = get_status();
      }
      if (s.state != static_cast<std::uint8_t>(DfuState::kIdle))
        throw Error(fmt::format("DFU: the device does not return to dfuIDLE (it is in {}, status {}): is it an STM32 "
                                "bootloader?", dfu_state_name(s.state), dfu_status_name(s.status)),
                    ErrorKind::kUnavailable);
    } catch (const DfuTransferError& e) {
      throw gone_or_failed(e, what);
    }
  }

  // DNLOAD, then GETSTATUS after each bwPollTimeout until dfuDNLOAD-IDLE (or the manifest states).
  void download(std::uint16_t block, std::span<const std::uint8_t> data, const std::string& what) {
    try {
      dev_.control_out(DfuRequest::kDnload, block, data);
    } catch (const DfuTransferError& e) {
      if (e.transfer_kind() != DfuTransferError::Kind::kStalled) throw gone_or_failed(e, what);
      throw refused(what);
    }
    std::chrono::milliseconds busy{0};
    for (std::size_t polls = 0;; ++polls) {
      Status s;
      try {
        s = get_status();
      } catch (const DfuTransferError& e) {
        throw gone_or_failed(e, what);
      }
      if (s.status != kStatusOk || s.state == static_cast<std::uint8_t>(DfuState::kError)) throw failed(s, what);
      if (s.state == static_cast<std::uint8_t>(DfuState::kDnloadIdle)) return;
      if (s.state != static_cast<std::uint8_t>(DfuState::kDnBusy) && s.state != static_cast<std::uint8_t>(DfuState::kDnloadSync))
        throw Error(fmt::format("DFU: {}: unexpected state {}", what, dfu_state_name(s.state)), ErrorKind::kUnavailable);
      busy += s.poll;
      total_busy_ += s.poll;
      if (busy > opt_.max_busy || polls >= opt_.max_polls)
        throw Error(fmt::format("DFU: {}: the device stayed busy for {} ms over {} polls (limit {} ms)", what,
                                busy.count(), polls + 1, opt_.max_busy.count()),
                    ErrorKind::kUnavailable);
      dev_.wait(s.poll);
    }
  }

  void command(std::uint8_t cmd, std::uint32_t address, const std::string& what) {
    const std::array<std::uint8_t, 5> c{cmd, static_cast<std::uint8_t>(address), static_cast<std::uint8_t>(address >> 8),
                                        static_cast<std::uint8_t>(address >> 16), static_cast<std::uint8_t>(address >> 24)};
    download(0, c, what);
  }

  std::size_t upload(std::uint16_t block, std::span<std::uint8_t> data, const std::string& what) {
    try {
      return dev_.control_in(DfuRequest::kUpload, block, data);
    } catch (const DfuTransferError& e) {
      if (e.transfer_kind() != DfuTransferError::Kind::kStalled) throw gone_or_failed(e, what);
      throw refused(what);
    }
  }

  void abort(const std::string& what) {
    try {
      dev_.control_out(DfuRequest::kAbort, 0, {});
    } catch (const DfuTransferError& e) {
      throw gone_or_failed(e, what);
    }
  }
  std::chrono::milliseconds total_busy() const { return total_busy_; }

 private:
  Error failed(const Status& s, const std::string& what) {
    clear_error();
    return Error(fmt::format("DFU: {} failed: the device reports {} ({})", what, dfu_status_name(s.status),
                             dfu_state_name(s.state)),
                 ErrorKind::kUnavailable);
  }
  // A stalled request: the device says why in GETSTATUS.
  Error refused(const std::string& what) {
    try {
      const Status s = get_status();
      clear_error();
      return Error(fmt::format("DFU: {} refused: the device reports {} ({})", what, dfu_status_name(s.status),
                               dfu_state_name(s.state)),
                   ErrorKind::kUnavailable);
    } catch (const DfuTransferError& e) {
      return gone_or_failed(e, what);
    }
  }
  static Error gone_or_failed(const DfuTransferError& e, const std::string& what) {
    if (e.transfer_kind() == DfuTransferError::Kind::kGone)
      return Error(fmt::format("DFU: the device disappeared during {}: the flash may hold a partial image; put the "
                               "board in its bootloader again (BOOT0 high at reset, if the firmware no longer "
                               "starts) and run the update again", what),
                   ErrorKind::kUnavailable);
    return Error(fmt::format("DFU: {}: {}", what, e.what()), ErrorKind::kUnavailable);
  }
  // Leaves the device idle for whoever comes next; a failure here changes nothing about the report.
  void clear_error() noexcept {
    try {
      dev_.control_out(DfuRequest::kClrStatus, 0, {});
    } catch (const DfuTransferError&) {
    }
  }

  DfuDevice& dev_;
  const DfuFlashOptions& opt_;
  std::chrono::milliseconds total_busy_{0};
};

// The sectors [base, base + bytes) touches, each writable and erasable.
std::vector<DfuSector> sectors_to_erase(const DfuMemoryLayout& layout, std::uint32_t base, std::size_t bytes) {
  std::vector<DfuSector> out;
  for (std::uint64_t a = base; a < std::uint64_t{base} + bytes;) {
    const DfuSector* s = layout.sector_at(static_cast<std::uint32_t>(a));
    if (s == nullptr)
      throw Error(fmt::format("DFU: the device's layout '{}' has no sector at 0x{:08X}: the image does not fit it",
                              layout.name, a),
                  ErrorKind::kInvalidInput);
    if (!s->erasable || !s->writable || !s->readable)
      throw Error(fmt::format("DFU: the sector at 0x{:08X} of '{}' is not readable, erasable and writable", s->address,
                              layout.name),
                  ErrorKind::kInvalidInput);
    out.push_back(*s);
    a = std::uint64_t{s->address} + s->bytes;
  }
  return out;
}

std::size_t block_count(std::size_t bytes, std::size_t block) { return (bytes + block - 1) / block; }

void check_block_size(std::size_t transfer, std::size_t image_bytes) {
  if (transfer == 0 || transfer > 0xFFFF)
    throw Error(fmt::format("DFU: wTransferSize {} is not in 1..65535", transfer), ErrorKind::kUnavailable);
  if (block_count(image_bytes, transfer) + 2 > 0xFFFF)
    throw Error(fmt::format("DFU: {} bytes need more than 65533 blocks of {}", image_bytes, transfer),
                ErrorKind::kInvalidInput);
}

void erase_sectors(DfuSession& s, const std::vector<DfuSector>& sectors, const DfuProgress& progress) {
  for (std::size_t i = 0; i < sectors.size(); ++i) {
    if (progress) progress(DfuPhase::kErase, i, sectors.size());
    s.command(kCmdErase, sectors[i].address,
              fmt::format("erase of the sector at 0x{:08X} ({} of {})", sectors[i].address, i + 1, sectors.size()));
  }
  if (progress) progress(DfuPhase::kErase, sectors.size(), sectors.size());
}

std::size_t write_blocks(DfuSession& s, const FirmwareImage& image, std::uint32_t base, std::size_t transfer,
                         const DfuProgress& progress) {
  const std::span<const std::uint8_t> bytes(image.bytes);
  const std::size_t blocks = block_count(bytes.size(), transfer);
  s.command(kCmdSetAddress, base, fmt::format("set address 0x{:08X}", base));
  for (std::size_t b = 0; b < blocks; ++b) {
    if (progress) progress(DfuPhase::kWrite, b * transfer, bytes.size());
    const std::size_t offset = b * transfer;
    s.download(static_cast<std::uint16_t>(b + 2), bytes.subspan(offset, std::min(transfer, bytes.size() - offset)),
               fmt::format("write of block {} of {} at 0x{:08X}", b + 1, blocks, base + offset));
  }
  if (progress) progress(DfuPhase::kWrite, bytes.size(), bytes.size());
  return blocks;
}

// Reads the image back (UPLOAD from the address pointer) and compares.
std::size_t verify_blocks(DfuSession& s, const FirmwareImage& image, std::uint32_t base, std::size_t transfer,
                          const DfuProgress& progress) {
  const std::vector<std::uint8_t>& bytes = image.bytes;
  const std::size_t blocks = block_count(bytes.size(), transfer);
  s.to_idle("the start of the read-back");
  s.command(kCmdSetAddress, base, fmt::format("set address 0x{:08X} for the read-back", base));
  s.abort("the start of the read-back");  // back to dfuIDLE, where UPLOAD starts
  std::vector<std::uint8_t> got(transfer);
  for (std::size_t b = 0; b < blocks; ++b) {
    if (progress) progress(DfuPhase::kVerify, b * transfer, bytes.size());
    const std::size_t offset = b * transfer;
    const std::size_t want = std::min(transfer, bytes.size() - offset);
    const std::string what = fmt::format("read-back of block {} of {} at 0x{:08X}", b + 1, blocks, base + offset);
    const std::size_t n = s.upload(static_cast<std::uint16_t>(b + 2), std::span(got).first(want), what);
    if (n != want)
      throw Error(fmt::format("DFU: verify failed: {} returned {} bytes, not {}", what, n, want), ErrorKind::kUnavailable);
    const auto diff = std::mismatch(got.begin(), got.begin() + static_cast<std::ptrdiff_t>(want),
                                    bytes.begin() + static_cast<std::ptrdiff_t>(offset));
    if (diff.first != got.begin() + static_cast<std::ptrdiff_t>(want)) {
      const std::size_t at = offset + static_cast<std::size_t>(diff.first - got.begin());
      throw Error(fmt::format("DFU: verify failed at 0x{:08X}: the flash holds 0x{:02X}, the image 0x{:02X} (the "
                              "image is not started; run the update again)",
                              base + at, *diff.first, *diff.second),
                  ErrorKind::kUnavailable);
    }
  }
  s.abort("the end of the read-back");
  if (progress) progress(DfuPhase::kVerify, bytes.size(), bytes.size());
  return bytes.size();
}

}  // namespace

DfuFlashReport dfu_flash(DfuDevice& device, const FirmwareImage& image, const DfuProgress& progress,
                         const DfuFlashOptions& options, const FirmwareTarget& target) {
  const DfuMemoryLayout layout = parse_dfuse_layout(device.alt_name());
  const std::size_t transfer = device.transfer_size();
  check_block_size(transfer, image.bytes.size());
  const std::vector<DfuSector> sectors = sectors_to_erase(layout, target.flash_base, image.bytes.size());
  DfuSession s(device, options);
  DfuFlashReport report;
  s.to_idle("the first status request (before anything was erased)");
  erase_sectors(s, sectors, progress);
  report.sectors_erased = sectors.size();
  report.blocks_written = write_blocks(s, image, target.flash_base, transfer, progress);
  if (options.verify) report.bytes_verified = verify_blocks(s, image, target.flash_base, transfer, progress);
  report.busy = s.total_busy();
  return report;
}

void dfu_leave(DfuDevice& device, std::uint32_t address) {
  const DfuFlashOptions options;
  DfuSession s(device, options);
  s.to_idle("the start of the firmware");
  s.command(kCmdSetAddress, address, fmt::format("set address 0x{:08X} to start the firmware", address));
  // The zero-length DNLOAD: dfuMANIFEST-SYNC; the GETSTATUS after it makes the bootloader jump, so the
  // device may answer it or vanish.
  try {
    device.control_out(DfuRequest::kDnload, 0, {});
  } catch (const DfuTransferError& e) {
    if (e.transfer_kind() == DfuTransferError::Kind::kGone) return;
    throw Error(fmt::format("DFU: start of the firmware at 0x{:08X} refused: {}", address, e.what()),
                ErrorKind::kUnavailable);
  }
  try {
    const Status st = s.get_status();
    if (st.status != kStatusOk)
      throw Error(fmt::format("DFU: start of the firmware failed: the device reports {} ({})", dfu_status_name(st.status),
                              dfu_state_name(st.state)),
                  ErrorKind::kUnavailable);
  } catch (const DfuTransferError&) {
    // Gone (or reset mid-transfer): the firmware is starting.
  }
}

}  // namespace magtrack
