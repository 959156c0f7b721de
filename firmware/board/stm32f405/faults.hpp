// Recovery on the board: fault handlers that leave a record in backup SRAM and reset, the reset
// cause, the independent watchdog, the brown-out level and the stack canary. The record's layout and
// the decoding are portable (app/fault_record.hpp, host-tested); this is the register work.
#pragma once

#include <cstdint>

#include "app/fault_record.hpp"

namespace magtrack::fw::stm32 {

struct BootReport {
  app::ResetCause cause = app::ResetCause::kUnknown;
  app::FaultRecord fault{};  // valid() only if the last reset came from a fault handler
};

// At boot: RCC_CSR's reset cause and the fault record in backup SRAM, both cleared afterwards so the
// next reset reports only what happens from now on.
BootReport read_boot_report();

// MemManage, BusFault and UsageFault get their own handlers (else they escalate to HardFault).
void enable_fault_handlers();

// The `fault` debug command's action: executes an undefined instruction (a UsageFault).
[[noreturn]] void inject_usage_fault();

// Records `kind` (with the caller's return address as pc), releases the battery hold and resets.
[[noreturn]] void fault_reset(app::FaultKind kind);

// Starts the IWDG with about `timeout_ms` (LSI 32 kHz nominal: 17..47 kHz, so 0.5x..1.9x).
void start_watchdog(std::uint32_t timeout_ms);
void feed_watchdog();

// Brown-out reset at level 3 (2.70 V) in the option bytes, programmed only when it is not set
// already (flash endurance). False if the option bytes could not be written.
bool ensure_brownout_level3();

// Writes the canary at the stack's limit (the linker script's _stack_limit) and returns its address.
inline constexpr std::uint32_t kStackCanary = 0x5AC0FFEE;
volatile std::uint32_t* place_stack_canary();

}  // namespace magtrack::fw::stm32
