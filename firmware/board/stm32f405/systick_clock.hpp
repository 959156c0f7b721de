// hw::Clock on the target: SysTick interrupt every millisecond; busy waits on the DWT cycle counter
// (CYCCNT), so a wait lasts the cycles it asks for whatever code the compiler made of the loop.
#pragma once

#include <cstdint>

#include "board/stm32f405/registers.hpp"
#include "hw/clock.hpp"
#include "hw/cycle_wait.hpp"

namespace magtrack::fw::stm32 {

struct DwtCycleCounter {
  [[gnu::always_inline]] std::uint32_t read() { return reg<dwt::kCyccnt>(); }
};

class SysTickClock final : public hw::Clock {
 public:
  // Starts SysTick at 1 kHz from the core clock and the DWT cycle counter.
  explicit SysTickClock(std::uint32_t core_hz);
  std::uint32_t now_ms() override;
  // The millisecond count plus the SysTick down-counter's progress into the current millisecond
  // (call from thread mode: the SysTick interrupt must be able to run).
  std::uint32_t now_us() override;
  void delay_us(std::uint32_t us) override;

  std::uint32_t core_hz() const { return core_hz_; }
  // False where CYCCNT does not count (QEMU does not emulate the DWT): waits shorter than a
  // millisecond then return at once and longer ones use the millisecond counter.
  bool has_cycle_counter() const { return has_cycles_; }

 private:
  std::uint32_t core_hz_;
  bool has_cycles_;
};

// The I2C bit waits on the cycle counter: at least `low_ns` / `high_ns`, measured from the call.
class CycleDelay final : public hw::BitDelay {
 public:
  CycleDelay(const SysTickClock& clock, std::uint32_t low_ns, std::uint32_t high_ns)
      : low_(clock.has_cycle_counter() ? hw::cycles_for_ns(clock.core_hz(), low_ns) : 0),
        high_(clock.has_cycle_counter() ? hw::cycles_for_ns(clock.core_hz(), high_ns) : 0) {}
  // Inlined into the I2C engine's bit loop (it is instantiated on this final class).
  [[gnu::always_inline]] void wait_low() override { wait(low_); }
  [[gnu::always_inline]] void wait_high() override { wait(high_); }

 private:
  [[gnu::always_inline]] static void wait(std::uint32_t cycles) {
    DwtCycleCounter counter;
    if (cycles != 0) hw::wait_cycles(counter, cycles);
  }
  std::uint32_t low_;
  std::uint32_t high_;
};

}  // namespace magtrack::fw::stm32
