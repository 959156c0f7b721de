#include "app/fault_record.hpp"

#include "app/ascii_format.hpp"

namespace magtrack::fw::app {
namespace {
constexpr std::size_t kWords = sizeof(FaultRecord) / 4 - 1;  // all but `check`
static_assert(sizeof(FaultRecord) == 40, "the record is ten words in backup SRAM");

// A rotate-and-add over the words, seeded so that an all-zero record does not check.
std::uint32_t checksum(const FaultRecord& r) {
  const std::uint32_t w[kWords] = {r.magic, static_cast<std::uint32_t>(r.kind), r.pc, r.lr, r.xpsr,
                                   r.cfsr, r.hfsr, r.mmfar, r.bfar};
  std::uint32_t c = 0xA5A5'5A5Au;
  for (std::uint32_t x : w) c = ((c << 5) | (c >> 27)) + (x ^ 0x9E37'79B9u);
  return c;
}

std::size_t append_hex32(char* out, std::size_t cap, std::size_t pos, std::uint32_t v) {
  constexpr char kDigits[] = "0123456789abcdef";
  if (pos + 10 > cap) return cap + 1;
  out[pos++] = '0';
  out[pos++] = 'x';
  for (int shift = 28; shift >= 0; shift -= 4) out[pos++] = kDigits[(v >> shift) & 0xFu];
  return pos;
}
}  // namespace

void seal(FaultRecord& r) {
  r.magic = FaultRecord::kMagic;
  r.check = checksum(r);
}

bool valid(const FaultRecord& r) {
  return r.magic == FaultRecord::kMagic && r.kind != FaultKind::kNone &&
         static_cast<std::uint32_t>(r.kind) <= static_cast<std::uint32_t>(FaultKind::kStackOverflow) &&
         r.check == checksum(r);
}

const char* fault_name(FaultKind k) {
  switch (k) {
    case FaultKind::kNone: return "none";
    case FaultKind::kHardFault: return "hardfault";
    case FaultKind::kMemManage: return "memmanage";
    case FaultKind::kBusFault: return "busfault";
    case FaultKind::kUsageFault: return "usagefault";
    case FaultKind::kStackOverflow: return "stack";
  }
  return "unknown";
}

std::size_t describe(const FaultRecord& r, char* out, std::size_t cap) {
  std::size_t pos = append_text(out, cap, 0, valid(r) ? fault_name(r.kind) : "none");
  if (valid(r)) {
    const char* names[] = {" fault_pc=", " fault_lr=", " fault_cfsr=", " fault_hfsr=", " fault_mmfar=", " fault_bfar="};
    const std::uint32_t values[] = {r.pc, r.lr, r.cfsr, r.hfsr, r.mmfar, r.bfar};
    for (std::size_t i = 0; i < 6; ++i) {
      pos = append_text(out, cap, pos, names[i]);
      pos = append_hex32(out, cap, pos, values[i]);
    }
  }
  return pos <= cap ? pos : 0;
}

ResetCause reset_cause_from_csr(std::uint32_t csr) {
  if ((csr & (1u << 31)) != 0) return ResetCause::kLowPower;
  if ((csr & (1u << 30)) != 0) return ResetCause::kWindowWatchdog;
  if ((csr & (1u << 29)) != 0) return ResetCause::kIndependentWatchdog;
  if ((csr & (1u << 28)) != 0) return ResetCause::kSoftware;
  if ((csr & (1u << 27)) != 0) return ResetCause::kPowerOn;
  if ((csr & (1u << 25)) != 0) return ResetCause::kBrownOut;
  if ((csr & (1u << 26)) != 0) return ResetCause::kPin;
  return ResetCause::kUnknown;
}

const char* reset_cause_name(ResetCause c) {
  switch (c) {
    case ResetCause::kLowPower: return "lowpower";
    case ResetCause::kWindowWatchdog: return "wwdg";
    case ResetCause::kIndependentWatchdog: return "iwdg";
    case ResetCause::kSoftware: return "software";
    case ResetCause::kPowerOn: return "poweron";
    case ResetCause::kPin: return "pin";
    case ResetCause::kBrownOut: return "brownout";
    case ResetCause::kUnknown: break;
  }
  return "unknown";
}

}  // namespace magtrack::fw::app
