#include "board/stm32f405/faults.hpp"

#include "board/stm32f405/pinout.hpp"
#include "board/stm32f405/registers.hpp"

extern "C" std::uint32_t _stack_limit[];  // linker script: _estack - _stack_size

namespace magtrack::fw::stm32 {
namespace {

app::FaultRecord* backup_record() { return reinterpret_cast<app::FaultRecord*>(kBackupSram); }  // NOLINT
// A second copy in main SRAM, which a reset does not clear either: where backup SRAM is not there
// (QEMU leaves it unimplemented) the record still reaches the next boot.
__attribute__((section(".noinit"))) app::FaultRecord g_fault_copy;

void enable_backup_sram() {
  reg<rcc::kApb1enr>() |= rcc::kApb1PwrEn;
  reg<pwr::kCr>() |= pwr::kCrDbp;
  reg<rcc::kAhb1enr>() |= rcc::kAhb1BkpsramEn;
  const std::uint32_t readback = reg<rcc::kAhb1enr>();  // the clock is on before the first access
  (void)readback;
}

[[noreturn]] void record_and_reset(app::FaultKind kind, std::uint32_t pc, std::uint32_t lr, std::uint32_t xpsr) {
  enable_backup_sram();
  app::FaultRecord r;
  r.kind = kind;
  r.pc = pc;
  r.lr = lr;
  r.xpsr = xpsr;
  r.cfsr = reg<scb::kCfsr>();
  r.hfsr = reg<scb::kHfsr>();
  r.mmfar = reg<scb::kMmfar>();
  r.bfar = reg<scb::kBfar>();
  app::seal(r);
  *backup_record() = r;
  g_fault_copy = r;
  // Off when on battery (the hold is what keeps it on); on USB power the reset below restarts it.
  gpio::at(board::kControlPort, gpio::kBsrr) = static_cast<std::uint32_t>(board::kBatteryHold) << 16;
  __asm volatile("dsb" ::: "memory");
  reg<scb::kAircr>() = scb::kAircrReset;
  __asm volatile("dsb" ::: "memory");
  for (;;) {
  }
}

}  // namespace

BootReport read_boot_report() {
  BootReport b;
  b.cause = app::reset_cause_from_csr(reg<rcc::kCsr>());
  reg<rcc::kCsr>() |= rcc::kCsrRmvf;
  enable_backup_sram();
  b.fault = *backup_record();
  if (!app::valid(b.fault)) b.fault = g_fault_copy;
  *backup_record() = app::FaultRecord{};
  g_fault_copy = app::FaultRecord{};
  return b;
}

void enable_fault_handlers() { reg<scb::kShcsr>() |= scb::kShcsrFaultsEnabled; }

void inject_usage_fault() {
  __asm volatile("udf #0");  // permanently undefined instruction: UsageFault (UNDEFINSTR)
  for (;;) {
  }
}

void fault_reset(app::FaultKind kind) {
  const auto pc = reinterpret_cast<std::uintptr_t>(__builtin_return_address(0));
  record_and_reset(kind, static_cast<std::uint32_t>(pc), 0, 0);
}

void start_watchdog(std::uint32_t timeout_ms) {
  constexpr std::uint32_t kLsiHz = 32'000, kPrescaler = 64;  // PR = 4: 500 Hz, up to 8.2 s
  std::uint32_t reload = timeout_ms * (kLsiHz / kPrescaler) / 1000;
  if (reload > 0xFFF) reload = 0xFFF;
  reg<iwdg::kKr>() = 0xCCCC;  // start (the LSI comes on with it)
  reg<iwdg::kKr>() = 0x5555;
  reg<iwdg::kPr>() = 4;
  reg<iwdg::kRlr>() = reload;
  for (int i = 0; i < 100'000 && reg<iwdg::kSr>() != 0; ++i) {
  }
  reg<iwdg::kKr>() = 0xAAAA;
}

void feed_watchdog() { reg<iwdg::kKr>() = 0xAAAA; }

bool ensure_brownout_level3() {
  if ((reg<flash::kOptcr>() & flash::kOptcrBorMask) == 0) return true;  // level 3 already
  reg<flash::kOptkeyr>() = flash::kOptKey1;
  reg<flash::kOptkeyr>() = flash::kOptKey2;
  if ((reg<flash::kOptcr>() & flash::kOptcrLock) != 0) return false;
  reg<flash::kOptcr>() = reg<flash::kOptcr>() & ~flash::kOptcrBorMask;
  reg<flash::kOptcr>() = reg<flash::kOptcr>() | flash::kOptcrStart;
  int polls = 0;
  for (; polls < 2'000'000 && (reg<flash::kSr>() & flash::kSrBsy) != 0; ++polls) {
  }
  reg<flash::kOptcr>() = reg<flash::kOptcr>() | flash::kOptcrLock;
  return polls < 2'000'000 && (reg<flash::kOptcr>() & flash::kOptcrBorMask) == 0;
}

volatile std::uint32_t* place_stack_canary() {
  volatile std::uint32_t* w = _stack_limit;
  *w = kStackCanary;
  return w;
}

}  // namespace magtrack::fw::stm32

// The fault entries: the stacked frame (MSP or PSP, per EXC_RETURN bit 2 in LR) holds r0-r3, r12,
// LR, PC, xPSR; magtrack_fault takes it and the kind.
extern "C" [[noreturn]] __attribute__((used)) void magtrack_fault(const std::uint32_t* frame, std::uint32_t kind) {
  magtrack::fw::stm32::record_and_reset(static_cast<magtrack::fw::app::FaultKind>(kind), frame[6], frame[5], frame[7]);
}

#define MAGTRACK_FAULT_ENTRY(name, kind)                                                             \
  extern "C" __attribute__((naked)) void name() {                                                    \
    __asm volatile("tst lr, #4\n ite eq\n mrseq r0, msp\n mrsne r0, psp\n movs r1, #" #kind "\n" \
                   " b magtrack_fault\n");                                                           \
  }
MAGTRACK_FAULT_ENTRY(HardFault_Handler, 1)
MAGTRACK_FAULT_ENTRY(MemManage_Handler, 2)
MAGTRACK_FAULT_ENTRY(BusFault_Handler, 3)
MAGTRACK_FAULT_ENTRY(UsageFault_Handler, 4)
#undef MAGTRACK_FAULT_ENTRY
static_assert(static_cast<int>(magtrack::fw::app::FaultKind::kHardFault) == 1 &&
              static_cast<int>(magtrack::fw::app::FaultKind::kUsageFault) == 4, "kinds in the entries above");
