#include "board/stm32f405/systick_clock.hpp"

namespace {
volatile std::uint32_t g_ms = 0;

// Enables CYCCNT (DEMCR.TRCENA powers the DWT, DWT_CTRL.CYCCNTENA starts the counter) and checks
// that it counts.
bool start_cycle_counter() {
  using namespace magtrack::fw::stm32;
  reg<scb_debug::kDemcr>() |= scb_debug::kDemcrTrcena;
  reg<dwt::kLar>() = dwt::kLarKey;
  reg<dwt::kCyccnt>() = 0;
  reg<dwt::kCtrl>() |= dwt::kCtrlCyccntena;
  const std::uint32_t before = reg<dwt::kCyccnt>();
  for (int i = 0; i < 16; ++i) __asm volatile("nop");
  return reg<dwt::kCyccnt>() != before;
}
}  // namespace

extern "C" void SysTick_Handler() { g_ms = g_ms + 1; }

namespace magtrack::fw::stm32 {

SysTickClock::SysTickClock(std::uint32_t core_hz) : core_hz_(core_hz), has_cycles_(start_cycle_counter()) {
  reg<systick::kLoad>() = core_hz / 1000 - 1;
  reg<systick::kVal>() = 0;
  reg<systick::kCtrl>() = 0x7;  // processor clock, interrupt, enable
}

std::uint32_t SysTickClock::now_ms() { return g_ms; }

std::uint32_t SysTickClock::now_us() {
  const std::uint32_t load = reg<systick::kLoad>();
  const std::uint32_t per_us = hw::cycles_per_us(core_hz_);
  for (;;) {
    const std::uint32_t ms = g_ms;
    std::uint32_t val = reg<systick::kVal>();
    std::uint32_t whole = ms;
    // The counter wrapped but its interrupt has not run yet (it is pending, or masked): the value
    // read may be from either side of the wrap, a second read is from after it.
    if ((reg<scb::kIcsr>() & scb::kIcsrPendstset) != 0) {
      val = reg<systick::kVal>();
      whole = ms + 1;
    }
    if (g_ms != ms) continue;  // the interrupt ran in between: read again
    // ms * 1000 wraps consistently: 2^32 ms * 1000 is a multiple of 2^32.
    return whole * 1000u + (load - val) / per_us;
  }
}

void SysTickClock::delay_us(std::uint32_t us) {
  if (has_cycles_) {
    DwtCycleCounter counter;
    hw::wait_us(counter, core_hz_, us);
    return;
  }
  // No cycle counter: whole milliseconds of SysTick, one more than asked (the current one is partial).
  const std::uint32_t ms = us / 1000;
  if (ms == 0) return;
  const std::uint32_t start = g_ms;
  while (g_ms - start <= ms) {
  }
}

}  // namespace magtrack::fw::stm32
