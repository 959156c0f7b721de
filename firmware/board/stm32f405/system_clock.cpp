#include "board/stm32f405/system_clock.hpp"

#include "board/stm32f405/registers.hpp"

namespace magtrack::fw::stm32 {
namespace {

constexpr std::uint32_t kHseHz = 8'000'000;
constexpr std::uint32_t kHsiHz = 16'000'000;
constexpr std::uint32_t kWaitLoops = 200'000;  // ~ a few ms at 16 MHz; HSE starts in < 2 ms

bool wait_bits(std::uintptr_t addr, std::uint32_t mask, std::uint32_t value) {
  for (std::uint32_t i = 0; i < kWaitLoops; ++i)
    if ((*reinterpret_cast<Reg*>(addr) & mask) == value) return true;
  return false;
}

// f_vco = f_in / M * N = 336 MHz; SYSCLK = f_vco / P (2) = 168 MHz; USB = f_vco / Q (7) = 48 MHz.
bool start_pll(std::uint32_t input_hz, bool from_hse) {
  const std::uint32_t m = input_hz / 1'000'000;
  const std::uint32_t n = 336, p_bits = 0 /* P = 2 */, q = 7;
  reg<rcc::kPllcfgr>() = m | (n << 6) | (p_bits << 16) | ((from_hse ? 1u : 0u) << 22) | (q << 24);
  reg<rcc::kCr>() |= (1u << 24);  // PLLON
  if (!wait_bits(rcc::kCr, 1u << 25, 1u << 25)) return false;
  // 5 wait states for 168 MHz at 2.7-3.6 V, prefetch and caches on; before switching.
  reg<flash::kAcr>() = 5u | (1u << 8) | (1u << 9) | (1u << 10);
  // AHB /1, APB1 /4 (42 MHz), APB2 /2 (84 MHz), then SYSCLK = PLL.
  std::uint32_t cfgr = reg<rcc::kCfgr>() & ~((0xFu << 4) | (0x7u << 10) | (0x7u << 13) | 0x3u);
  cfgr |= (0x5u << 10) | (0x4u << 13);
  reg<rcc::kCfgr>() = cfgr;
  reg<rcc::kCfgr>() = cfgr | 0x2u;
  return wait_bits(rcc::kCfgr, 0x3u << 2, 0x2u << 2);
}

}  // namespace

SystemClock init_system_clock() {
  reg<rcc::kCr>() |= (1u << 16);  // HSEON
  if (wait_bits(rcc::kCr, 1u << 17, 1u << 17) && start_pll(kHseHz, true))
    return {ClockSource::kPllFromHse, 168'000'000, 42'000'000, 84'000'000};
  reg<rcc::kCr>() &= ~(1u << 16);
  if (wait_bits(rcc::kCr, 1u << 1, 1u << 1) && start_pll(kHsiHz, false))
    return {ClockSource::kPllFromHsi, 168'000'000, 42'000'000, 84'000'000};
  // No PLL: stay on HSI with all prescalers at 1.
  reg<rcc::kCfgr>() = 0;
  return {ClockSource::kHsi16, kHsiHz, kHsiHz, kHsiHz};
}

}  // namespace magtrack::fw::stm32
