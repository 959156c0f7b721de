// A simulated DfuSe 1.1a device (the STM32 ROM bootloader's USB DFU, AN3156) behind the DfuDevice
// interface the update client uses: the DFU 1.1 state machine (requests outside their states stall and
// leave dfuERROR/errSTALLEDPKT), the DfuSe commands (set address pointer, sector erase), block writes
// and reads at pointer + (block - 2) * wTransferSize, manifestation ("leave"), and a NOR flash: erase
// sets a sector to 0xFF, programming can only clear bits. Every DNLOAD's operation runs at the first
// GETSTATUS and keeps the device busy for bwPollTimeout on its own clock, which only wait() advances;
// a GETSTATUS before that is a protocol error (recorded, and stalled).
//
// Faults a test can set: a status error on one write block, a flash byte that cannot be programmed (a
// verify mismatch), the device disappearing after N requests, a device that never stops being busy.
#pragma once

#include <algorithm>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "magtrack/dfu.hpp"

namespace magtrack::test {

class FakeDfuseDevice final : public DfuDevice {
 public:
  static constexpr const char* kF405Layout = "@Internal Flash  /0x08000000/04*016Kg,01*064Kg,07*128Kg";
  static constexpr std::uint32_t kFlashBase = 0x0800'0000;

  explicit FakeDfuseDevice(std::string layout = kF405Layout, std::size_t transfer_size = 2048)
      : layout_text_(std::move(layout)), layout_(parse_dfuse_layout(layout_text_)), transfer_(transfer_size) {
    const DfuSector& last = layout_.sectors.back();
    flash_.assign(last.address + last.bytes - layout_.sectors.front().address, kOldContent);
  }

  // ---- faults --------------------------------------------------------------------------------------
  std::optional<std::uint16_t> fail_write_block;         // this DNLOAD block reports errPROG
  std::optional<std::uint32_t> unprogrammable_byte_at;   // this flash byte stays as erased (0xFF)
  std::optional<std::size_t> disappear_after_requests;   // then every transfer finds no device
  bool busy_forever = false;                             // every operation stays dfuDNBUSY

  // ---- what a test looks at ------------------------------------------------------------------------
  static constexpr std::uint8_t kOldContent = 0x5A;  // the flash before the update
  std::uint8_t flash_at(std::uint32_t address) const { return flash_[address - kFlashBase]; }
  std::vector<std::uint8_t> flash(std::uint32_t address, std::size_t n) const {
    const auto first = flash_.begin() + static_cast<std::ptrdiff_t>(address - kFlashBase);
    return {first, first + static_cast<std::ptrdiff_t>(n)};
  }
  std::vector<std::string> protocol_errors;  // requests a correct host never sends
  std::size_t erases = 0;
  std::size_t requests = 0;
  std::optional<std::uint32_t> started_at;   // the address "leave" jumped to
  std::uint64_t now_ms = 0;                  // the device's clock (advanced by wait())
  DfuState state() const { return state_; }
  void enter_error(std::uint8_t status) { fail(status); }

  // ---- DfuDevice ----------------------------------------------------------------------------------
  void control_out(DfuRequest request, std::uint16_t value, std::span<const std::uint8_t> data) override {
    arrive();
    switch (request) {
      case DfuRequest::kDnload: return dnload(value, data);
      case DfuRequest::kClrStatus:
        if (state_ != DfuState::kError) return stall("CLRSTATUS outside dfuERROR");
        status_ = 0;
        state_ = DfuState::kIdle;
        return;
      case DfuRequest::kAbort:
        if (state_ != DfuState::kIdle && state_ != DfuState::kDnloadIdle && state_ != DfuState::kUploadIdle &&
            state_ != DfuState::kDnloadSync && state_ != DfuState::kManifestSync)
          return stall("ABORT in " + dfu_state_name(static_cast<std::uint8_t>(state_)));
        state_ = DfuState::kIdle;
        return;
      default: return stall("unexpected OUT request");
    }
  }

  std::size_t control_in(DfuRequest request, std::uint16_t value, std::span<std::uint8_t> data) override {
    arrive();
    switch (request) {
      case DfuRequest::kGetStatus: return get_status(data);
      case DfuRequest::kGetState:
        if (data.empty()) return 0;
        data[0] = static_cast<std::uint8_t>(state_);
        return 1;
      case DfuRequest::kUpload: return upload(value, data);
      default: stall("unexpected IN request"); return 0;
    }
  }

  std::string alt_name() const override { return layout_text_; }
  std::size_t transfer_size() const override { return transfer_; }
  void wait(std::chrono::milliseconds duration) override { now_ms += static_cast<std::uint64_t>(duration.count()); }

 private:
  static constexpr std::uint8_t kErrTarget = 1, kErrProg = 6, kErrAddress = 8, kErrStalledPkt = 15;
  static constexpr std::uint32_t kWriteMs = 40;  // one 2 KB block at x8 (RM0090: 16 us per byte, typ.)

  void arrive() {
    ++requests;
    if (disappear_after_requests && requests > *disappear_after_requests) gone_ = true;
    if (gone_) throw DfuTransferError(DfuTransferError::Kind::kGone, "usb: no such device (it may have been disconnected)");
  }

  [[noreturn]] void stall(const std::string& why) {
    state_ = DfuState::kError;
    status_ = kErrStalledPkt;
    throw DfuTransferError(DfuTransferError::Kind::kStalled, "usb: pipe error (stall): " + why);
  }
  void protocol_error(const std::string& why) {
    protocol_errors.push_back(why);
    stall(why);
  }
  void fail(std::uint8_t status) {
    status_ = status;
    state_ = DfuState::kError;
  }

  void dnload(std::uint16_t block, std::span<const std::uint8_t> data) {
    if (state_ != DfuState::kIdle && state_ != DfuState::kDnloadIdle)
      return protocol_error("DNLOAD in " + dfu_state_name(static_cast<std::uint8_t>(state_)));
    if (data.size() > transfer_) return protocol_error("DNLOAD longer than wTransferSize");
    if (data.empty()) {
      if (block != 0) return protocol_error("zero-length DNLOAD with a block number");
      state_ = DfuState::kManifestSync;
      return;
    }
    if (block == 1) return stall("DNLOAD block 1");
    pending_block_ = block;
    pending_.assign(data.begin(), data.end());
    state_ = DfuState::kDnloadSync;
  }

  std::size_t get_status(std::span<std::uint8_t> out) {
    if (out.size() < 6) protocol_error("GETSTATUS shorter than 6 bytes");
    std::uint32_t poll = 0;
    if (state_ == DfuState::kDnloadSync) {
      poll = run_pending();
    } else if (state_ == DfuState::kDnBusy) {
      if (now_ms < busy_until_) protocol_error("GETSTATUS before bwPollTimeout had passed");
      if (busy_forever) {
        poll = 100;
        busy_until_ = now_ms + poll;
      } else {
        state_ = pending_status_ == 0 ? DfuState::kDnloadIdle : DfuState::kError;
        status_ = pending_status_;
      }
    } else if (state_ == DfuState::kManifestSync) {
      // DfuSe leave: answer, then jump to the address pointer (the device resets and is gone).
      started_at = pointer_;
      gone_ = true;
      state_ = DfuState::kManifest;
    }
    out[0] = status_;
    out[1] = static_cast<std::uint8_t>(poll);
    out[2] = static_cast<std::uint8_t>(poll >> 8);
    out[3] = static_cast<std::uint8_t>(poll >> 16);
    out[4] = static_cast<std::uint8_t>(state_);
    out[5] = 0;
    return 6;
  }

  // The operation of the last DNLOAD; returns its bwPollTimeout and leaves dfuDNBUSY.
  std::uint32_t run_pending() {
    std::uint32_t ms = kWriteMs;
    pending_status_ = pending_block_ == 0 ? run_command(ms) : write_block(pending_block_);
    state_ = DfuState::kDnBusy;
    busy_until_ = now_ms + ms;
    return ms;
  }

  std::uint8_t run_command(std::uint32_t& ms) {
    if (pending_.size() != 5) return kErrTarget;  // only the addressed commands are modelled
    const std::uint32_t address = static_cast<std::uint32_t>(pending_[1] | (pending_[2] << 8) | (pending_[3] << 16)) |
                                  (static_cast<std::uint32_t>(pending_[4]) << 24);
    const DfuSector* s = layout_.sector_at(address);
    if (s == nullptr) return kErrTarget;
    if (pending_[0] == 0x21) {
      pointer_ = address;
      ms = 1;
      return 0;
    }
    if (pending_[0] != 0x41 || !s->erasable) return kErrTarget;
    std::fill_n(flash_.begin() + static_cast<std::ptrdiff_t>(s->address - kFlashBase), s->bytes, std::uint8_t{0xFF});
    ++erases;
    ms = s->bytes / 64;  // 16 KB: 256 ms ... 128 KB: 2 s (RM0090's order of magnitude)
    return 0;
  }

  std::uint8_t write_block(std::uint16_t block) {
    if (fail_write_block && *fail_write_block == block) return kErrProg;
    const std::uint64_t address = std::uint64_t{pointer_} + std::uint64_t{block - 2u} * transfer_;
    if (!writable(address, pending_.size())) return kErrAddress;
    for (std::size_t i = 0; i < pending_.size(); ++i) {
      const auto a = static_cast<std::uint32_t>(address + i);
      if (unprogrammable_byte_at && *unprogrammable_byte_at == a) continue;
      flash_[a - kFlashBase] &= pending_[i];  // NOR flash: programming only clears bits
    }
    return 0;
  }

  bool writable(std::uint64_t address, std::size_t n) const {
    for (std::uint64_t a = address; a < address + n; ++a) {
      const DfuSector* s = a > 0xFFFF'FFFFULL ? nullptr : layout_.sector_at(static_cast<std::uint32_t>(a));
      if (s == nullptr || !s->writable) return false;
    }
    return true;
  }

  std::size_t upload(std::uint16_t block, std::span<std::uint8_t> out) {
    if (state_ != DfuState::kIdle && state_ != DfuState::kUploadIdle)
      protocol_error("UPLOAD in " + dfu_state_name(static_cast<std::uint8_t>(state_)));
    if (block < 2 || out.size() > transfer_) protocol_error("UPLOAD block < 2 or longer than wTransferSize");
    const std::uint64_t address = std::uint64_t{pointer_} + std::uint64_t{block - 2u} * transfer_;
    const DfuSector* s = layout_.sector_at(static_cast<std::uint32_t>(address));
    if (s == nullptr || !s->readable || address + out.size() > kFlashBase + flash_.size()) stall("UPLOAD outside the flash");
    std::copy_n(flash_.begin() + static_cast<std::ptrdiff_t>(address - kFlashBase), out.size(), out.begin());
    state_ = DfuState::kUploadIdle;
    return out.size();
  }

  std::string layout_text_;
  DfuMemoryLayout layout_;
  std::size_t transfer_;
  std::vector<std::uint8_t> flash_;
  DfuState state_ = DfuState::kIdle;
  std::uint8_t status_ = 0;
  std::uint32_t pointer_ = kFlashBase;
  std::uint16_t pending_block_ = 0;
  std::vector<std::uint8_t> pending_;
  std::uint8_t pending_status_ = 0;
  std::uint64_t busy_until_ = 0;
  bool gone_ = false;
};

}  // namespace magtrack::test
