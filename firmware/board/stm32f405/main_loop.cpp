#include "board/stm32f405/main_loop.hpp"

#include "board/stm32f405/faults.hpp"

namespace magtrack::fw::stm32 {
namespace {
// The watchdog is fed only while no task is later than this; it resets after ~1 s without a feed.
constexpr std::uint32_t kTaskDeadlineMs = 100;
constexpr std::uint32_t kWatchdogMs = 1000;
}  // namespace

void run_application(app::Application& application, hw::Clock& clock, app::LinkPoller& links) {
  app::Scheduler& scheduler = application.scheduler();
  scheduler.set_stack_canary(place_stack_canary(), kStackCanary);
  start_watchdog(kWatchdogMs);
  for (;;) {
    const std::uint32_t t = clock.now_ms();
    if (scheduler.on_time(t, kTaskDeadlineMs)) feed_watchdog();
    application.run_due(t);
    if (!scheduler.stack_intact()) fault_reset(app::FaultKind::kStackOverflow);
    links.poll();  // keep the links busy between tasks
  }
}

}  // namespace magtrack::fw::stm32
