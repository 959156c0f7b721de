// What survives a reset for the next boot's `status`: the record a fault handler leaves (in backup
// SRAM on the board) and the reset cause the MCU reports (RCC_CSR). Portable: the layout, its check
// and the decoding are host-tested; the board only copies registers in and out.
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::fw::app {

enum class FaultKind : std::uint32_t {
  kNone = 0,
  kHardFault = 1,
  kMemManage = 2,
  kBusFault = 3,
  kUsageFault = 4,
  kStackOverflow = 5,  // the scheduler found the stack canary overwritten
};

struct FaultRecord {
  static constexpr std::uint32_t kMagic = 0x4D544654;  // "MTFT"
  std::uint32_t magic = 0;
  FaultKind kind = FaultKind::kNone;
  std::uint32_t pc = 0, lr = 0, xpsr = 0;   // stacked by the exception entry
  std::uint32_t cfsr = 0, hfsr = 0;         // SCB fault status (configurable, hard)
  std::uint32_t mmfar = 0, bfar = 0;        // fault addresses (valid per CFSR MMARVALID / BFARVALID)
  std::uint32_t check = 0;                  // over the words above: a torn or random record fails
};

// Sets magic and check (call last, after the fields).
void seal(FaultRecord& r);
// A sealed record of a known kind (power-on garbage and cleared memory are not).
bool valid(const FaultRecord& r);
const char* fault_name(FaultKind k);
// "<kind> fault_pc=0x........ fault_lr=0x........ fault_cfsr=0x........ fault_hfsr=0x........
// fault_mmfar=0x........ fault_bfar=0x........" (or "none"): the tail of `status` after "fault=".
// Returns the length, 0 if it does not fit in cap.
std::size_t describe(const FaultRecord& r, char* out, std::size_t cap);

// RCC_CSR reset flags (RM0090 7.3.21), most specific first: every internal reset also sets PINRSTF
// (the reset pin follows it) and a power-on also BORRSTF, so the pin counts only when alone.
enum class ResetCause : std::uint8_t { kUnknown, kLowPower, kWindowWatchdog, kIndependentWatchdog, kSoftware, kPowerOn, kPin, kBrownOut };
ResetCause reset_cause_from_csr(std::uint32_t csr);
const char* reset_cause_name(ResetCause c);

}  // namespace magtrack::fw::app
