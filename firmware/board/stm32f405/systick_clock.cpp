#include "board/stm32f405/systick_clock.hpp"

#include "board/stm32f405/registers.hpp"

namespace {
volatile std::uint32_t g_ms = 0;

// One spin iteration is ~4 cycles (subs + bne + nop, with flash wait states hidden by the ART cache).
constexpr std::uint32_t kCyclesPerLoop = 4;

inline void spin(std::uint32_t loops) {
  for (std::uint32_t i = loops; i != 0; --i) __asm volatile("nop");
}
}  // namespace

extern "C" void SysTick_Handler() { g_ms = g_ms + 1; }

namespace magtrack::fw::stm32 {

SysTickClock::SysTickClock(std::uint32_t core_hz) : loops_per_us_(core_hz / 1'000'000 / kCyclesPerLoop) {
  reg<systick::kLoad>() = core_hz / 1000 - 1;
  reg<systick::kVal>() = 0;
  reg<systick::kCtrl>() = 0x7;  // processor clock, interrupt, enable
}

std::uint32_t SysTickClock::now_ms() { return g_ms; }

void SysTickClock::delay_us(std::uint32_t us) { spin(us * loops_per_us_); }

SpinDelay::SpinDelay(std::uint32_t core_hz, std::uint32_t ns)
    : loops_(static_cast<std::uint32_t>(static_cast<std::uint64_t>(core_hz) * ns / 1'000'000'000u / kCyclesPerLoop)) {}

void SpinDelay::wait() { spin(loops_); }

}  // namespace magtrack::fw::stm32
