#include "board/qemu_netduinoplus2/timer_clock.hpp"

#include "board/stm32f405/registers.hpp"

namespace magtrack::fw::qemu {
using namespace stm32;

TimerClock::TimerClock() {
  reg<rcc::kApb1enr>() |= tim2::kRccApb1enrTim2en;
  reg<tim2::kCr1>() = 0;
  reg<tim2::kPsc>() = kTimerInputHz / 1'000'000 - 1;
  reg<tim2::kArr>() = 0xFFFF'FFFFu;
  reg<tim2::kEgr>() = tim2::kEgrUg;  // the prescaler takes effect at an update event
  reg<tim2::kCnt>() = 0;
  reg<tim2::kCr1>() = tim2::kCr1Cen;
  last_count_ = reg<tim2::kCnt>();
}

std::uint64_t TimerClock::advance() {
  const std::uint32_t count = reg<tim2::kCnt>();
  total_us_ += static_cast<std::uint32_t>(count - last_count_);  // wrap-safe: called far more often than every 71 min
  last_count_ = count;
  return total_us_;
}

void TimerClock::delay_us(std::uint32_t us) {
  const std::uint32_t start = now_us();
  while (now_us() - start < us) {
  }
}

}  // namespace magtrack::fw::qemu
