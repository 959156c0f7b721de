// Cooperative scheduler (paper Section 8): a fixed table of tasks, each with its own period; the
// main loop calls run_due() as often as it can and every task whose time has come runs once.
//
// A period is "count runs per `ms` milliseconds" so rates that do not divide 1000 (e.g. 150 Sa/s)
// keep their exact average rate without drift. Times are a wrapping 32-bit millisecond counter:
// all comparisons use differences, so the 49.7-day wrap-around is invisible. A task that falls more
// than one of its periods behind (a second run is already due) runs once and skips the missed runs
// (counted in skipped(), "overruns") instead of bursting; it stays on its time grid. With a clock,
// every run is timed and the longest kept (worst_us()).
#pragma once

#include <cstddef>
#include <cstdint>

#include "hw/clock.hpp"

namespace magtrack::fw::app {

class Task {
 public:
  virtual ~Task() = default;
  virtual void run(std::uint32_t now_ms) = 0;
  // Called before a run that comes after `runs` skipped ones (a task that counts slots, e.g. a
  // sequence number, keeps counting them).
  virtual void skipped(std::uint32_t runs) { (void)runs; }

 protected:
  Task() = default;
  Task(const Task&) = default;
  Task& operator=(const Task&) = default;
};

struct Period {
  std::uint32_t ms = 1000;  // interval
  std::uint32_t count = 1;  // runs per interval
  static constexpr Period every_ms(std::uint32_t ms) { return {ms == 0 ? 1 : ms, 1}; }
  static constexpr Period per_second(std::uint32_t hz) { return {1000, hz == 0 ? 1 : hz}; }
};

class Scheduler {
 public:
  static constexpr std::size_t kMaxTasks = 8;
  using TaskId = std::size_t;
  static constexpr TaskId kInvalid = kMaxTasks;

  // clock: times each run (now_us) for worst_us(); nullptr = no timing.
  explicit Scheduler(hw::Clock* clock = nullptr) : clock_(clock) {}

  // Registers a task; its first run is one period after now_ms. Returns kInvalid when the table is full.
  TaskId add(Task& task, Period period, std::uint32_t now_ms, bool enabled = true);
  // Changes the period; the new one counts from now_ms.
  void set_period(TaskId id, Period period, std::uint32_t now_ms);
  // Enabling restarts the task's period at now_ms.
  void set_enabled(TaskId id, bool enabled, std::uint32_t now_ms);
  bool enabled(TaskId id) const { return id < used_ && tasks_[id].enabled; }

  // Runs every enabled task that is due, in registration order. Returns the number of runs.
  std::size_t run_due(std::uint32_t now_ms);

  std::uint32_t runs(TaskId id) const { return id < used_ ? tasks_[id].runs : 0; }
  std::uint32_t skipped(TaskId id) const { return id < used_ ? tasks_[id].skipped : 0; }
  std::uint32_t worst_us(TaskId id) const { return id < used_ ? tasks_[id].worst_us : 0; }
  // Over all tasks: missed runs, and the longest single run (and whose it was).
  std::uint32_t total_skipped() const;
  std::uint32_t worst_us() const;
  TaskId worst_task() const;

  // Whether every enabled task is on time: none has had a run due for longer than deadline_ms.
  // Call before run_due(); the watchdog is fed only then, so a loop that stalls (a task blocking
  // for too long, again and again) ends in a reset. False too once the stack canary is gone.
  bool on_time(std::uint32_t now_ms, std::uint32_t deadline_ms) const;

  // Stack guard: a word at the stack's limit holding `expected`, checked after every run.
  void set_stack_canary(const volatile std::uint32_t* word, std::uint32_t expected) {
    canary_ = word;
    canary_value_ = expected;
  }
  bool stack_intact() const { return !stack_overflow_; }

 private:
  struct Entry {
    Task* task = nullptr;
    Period period{};
    std::uint32_t origin = 0;  // start of the current interval
    std::uint32_t done = 0;    // runs made in the current interval
    bool enabled = false;
    std::uint32_t runs = 0;
    std::uint32_t skipped = 0;
    std::uint32_t worst_us = 0;
  };
  static std::uint64_t owed(const Entry& e, std::uint32_t now_ms);
  static void advance(Entry& e, std::uint64_t owed_runs);
  void run_timed(Entry& e, std::uint32_t now_ms);

  hw::Clock* clock_;
  const volatile std::uint32_t* canary_ = nullptr;
  std::uint32_t canary_value_ = 0;
  bool stack_overflow_ = false;
  Entry tasks_[kMaxTasks];
  std::size_t used_ = 0;
};

}  // namespace magtrack::fw::app
