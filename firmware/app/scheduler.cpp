#include "app/scheduler.hpp"

namespace magtrack::fw::app {

Scheduler::TaskId Scheduler::add(Task& task, Period period, std::uint32_t now_ms, bool enabled) {
  if (used_ == kMaxTasks) return kInvalid;
  Entry& e = tasks_[used_];
  e = Entry{};
  e.task = &task;
  e.period = period;
  e.origin = now_ms;
  e.enabled = enabled;
  return used_++;
}

void Scheduler::set_period(TaskId id, Period period, std::uint32_t now_ms) {
  if (id >= used_) return;
  tasks_[id].period = period;
  tasks_[id].origin = now_ms;
  tasks_[id].done = 0;
}

void Scheduler::set_enabled(TaskId id, bool enabled, std::uint32_t now_ms) {
  if (id >= used_) return;
  Entry& e = tasks_[id];
  if (enabled && !e.enabled) {
    e.origin = now_ms;
    e.done = 0;
  }
  e.enabled = enabled;
}

// Run number done+1 of the interval is due at origin + (done+1) * ms / count.
bool Scheduler::due(const Entry& e, std::uint32_t now_ms) {
  const std::uint32_t diff = now_ms - e.origin;
  if (diff >= 0x8000'0000u) return false;  // now is before the origin (set from a later timestamp)
  const std::uint64_t elapsed = diff;
  return elapsed * e.period.count >= static_cast<std::uint64_t>(e.done + 1) * e.period.ms;
}

std::size_t Scheduler::run_due(std::uint32_t now_ms) {
  std::size_t ran = 0;
  for (std::size_t i = 0; i < used_; ++i) {
    Entry& e = tasks_[i];
    if (!e.enabled || !due(e, now_ms)) continue;
    ++e.done;
    if (e.done >= e.period.count) {  // interval complete: the next one starts where this one ended
      e.origin += e.period.ms;
      e.done = 0;
    }
    // More than a whole interval behind (a long blocking task, a debugger halt): drop the backlog.
    const std::uint32_t behind = now_ms - e.origin;
    if (behind >= e.period.ms && behind < 0x8000'0000u) {
      const std::uint64_t missed = static_cast<std::uint64_t>(behind) * e.period.count / e.period.ms;
      e.skipped += static_cast<std::uint32_t>(missed);
      e.origin = now_ms;
      e.done = 0;
    }
    ++e.runs;
    e.task->run(now_ms);
    ++ran;
  }
  return ran;
}

}  // namespace magtrack::fw::app
