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

// Runs of the current interval whose time has come: run k (1-based) is due at origin + k * ms / count.
std::uint64_t Scheduler::owed(const Entry& e, std::uint32_t now_ms) {
  const std::uint32_t diff = now_ms - e.origin;
  if (diff >= 0x8000'0000u) return 0;  // now is before the origin (set from a later timestamp)
  return static_cast<std::uint64_t>(diff) * e.period.count / e.period.ms;
}

// Marks the runs up to `owed_runs` as made and moves the origin over the whole intervals passed,
// so the task keeps its time grid (and its exact average rate) across skips.
void Scheduler::advance(Entry& e, std::uint64_t owed_runs) {
  const std::uint64_t intervals = owed_runs / e.period.count;
  e.origin += static_cast<std::uint32_t>(intervals * e.period.ms);
  e.done = static_cast<std::uint32_t>(owed_runs % e.period.count);
}

void Scheduler::run_timed(Entry& e, std::uint32_t now_ms) {
  ++e.runs;
  if (clock_ == nullptr) {
    e.task->run(now_ms);
    return;
  }
  const std::uint32_t t0 = clock_->now_us();
  e.task->run(now_ms);
  const std::uint32_t took = clock_->now_us() - t0;
  if (took > e.worst_us) e.worst_us = took;
}

std::size_t Scheduler::run_due(std::uint32_t now_ms) {
  std::size_t ran = 0;
  for (std::size_t i = 0; i < used_; ++i) {
    Entry& e = tasks_[i];
    if (!e.enabled) continue;
    const std::uint64_t n = owed(e, now_ms);
    if (n <= e.done) continue;
    // Run done+1 is due; every run owed beyond it means the task is a period or more behind
    // (a long blocking task, a debugger halt): those are dropped, this one runs now.
    const std::uint64_t missed = n - e.done - 1;
    e.skipped += static_cast<std::uint32_t>(missed);
    advance(e, n);
    if (missed != 0) e.task->skipped(static_cast<std::uint32_t>(missed));
    run_timed(e, now_ms);
    ++ran;
    if (canary_ != nullptr && *canary_ != canary_value_) {
      stack_overflow_ = true;  // memory below the stack is no longer trustworthy: run nothing more
      break;
    }
  }
  return ran;
}

bool Scheduler::on_time(std::uint32_t now_ms, std::uint32_t deadline_ms) const {
  if (stack_overflow_) return false;
  for (std::size_t i = 0; i < used_; ++i) {
    const Entry& e = tasks_[i];
    if (!e.enabled || owed(e, now_ms) <= e.done) continue;
    // Due time of run done+1: the first ms at which owed() counts it.
    const std::uint64_t k = e.done + 1ull;
    const auto due = static_cast<std::uint32_t>(e.origin + (k * e.period.ms + e.period.count - 1) / e.period.count);
    if (now_ms - due > deadline_ms) return false;
  }
  return true;
}

std::uint32_t Scheduler::total_skipped() const {
  std::uint32_t n = 0;
  for (std::size_t i = 0; i < used_; ++i) n += tasks_[i].skipped;
  return n;
}

Scheduler::TaskId Scheduler::worst_task() const {
  TaskId worst = kInvalid;
  for (std::size_t i = 0; i < used_; ++i)
    if (worst == kInvalid || tasks_[i].worst_us > tasks_[worst].worst_us) worst = i;
  return worst;
}

std::uint32_t Scheduler::worst_us() const {
  const TaskId id = worst_task();
  return id == kInvalid ? 0 : tasks_[id].worst_us;
}

}  // namespace magtrack::fw::app
