// The cooperative scheduler against a fake millisecond clock, including the 2^32 wrap-around.
#include "app/scheduler.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstdint>
#include <vector>

#include "sim/models/fake_clock.hpp"

namespace magtrack::fw {
namespace {

using app::Period;
using app::Scheduler;

class RecordingTask final : public app::Task {
 public:
  void run(std::uint32_t now_ms) override { times.push_back(now_ms); }
  std::vector<std::uint32_t> times;
};

// Calls run_due every millisecond from `from` for `ms` milliseconds (wrapping).
void run_for(Scheduler& s, std::uint32_t from, std::uint32_t ms) {
  for (std::uint32_t t = 0; t < ms; ++t) s.run_due(from + t);
}

TEST(Scheduler, PaperTaskPeriods) {
  Scheduler s;
  RecordingTask buttons, usb, misc, sensors, temperature;
  s.add(buttons, Period::every_ms(5), 0);
  s.add(usb, Period::every_ms(10), 0);
  s.add(misc, Period::every_ms(1000), 0);
  s.add(sensors, Period::per_second(100), 0);
  s.add(temperature, Period::every_ms(100), 0);
  run_for(s, 0, 2001);  // t = 0 .. 2000 inclusive
  EXPECT_EQ(buttons.times.size(), 400u);
  EXPECT_EQ(usb.times.size(), 200u);
  EXPECT_EQ(misc.times.size(), 2u);
  EXPECT_EQ(sensors.times.size(), 200u);
  EXPECT_EQ(temperature.times.size(), 20u);
  EXPECT_EQ(buttons.times[0], 5u);
  EXPECT_EQ(buttons.times[1], 10u);
  EXPECT_EQ(misc.times[1], 2000u);
}

TEST(Scheduler, RatesThatDoNotDivideASecondKeepTheirAverage) {
  Scheduler s;
  RecordingTask t;
  s.add(t, Period::per_second(150), 0);
  run_for(s, 1, 3000);  // up to t = 3000
  EXPECT_EQ(t.times.size(), 450u);
  for (std::size_t i = 1; i < t.times.size(); ++i) {
    const std::uint32_t gap = t.times[i] - t.times[i - 1];
    EXPECT_TRUE(gap == 6 || gap == 7) << "gap " << gap << " at run " << i;
  }
}

TEST(Scheduler, WrapAroundOfTheMillisecondCounterIsInvisible) {
  Scheduler s;
  RecordingTask t, fast;
  const std::uint32_t start = 0xFFFF'FF00u;  // 256 ms before the wrap
  s.add(t, Period::every_ms(100), start);
  s.add(fast, Period::per_second(200), start);
  run_for(s, start, 1001);
  ASSERT_EQ(t.times.size(), 10u);
  for (std::size_t i = 0; i < t.times.size(); ++i)
    EXPECT_EQ(t.times[i], static_cast<std::uint32_t>(start + 100u * (i + 1)));
  EXPECT_EQ(fast.times.size(), 200u);
  EXPECT_LT(t.times[2], t.times[1]) << "the counter did wrap during the test";
}

TEST(Scheduler, DisabledTasksDoNotRunAndRestartTheirPeriodWhenEnabled) {
  Scheduler s;
  RecordingTask t;
  const auto id = s.add(t, Period::every_ms(10), 0, false);
  run_for(s, 0, 100);
  EXPECT_TRUE(t.times.empty());
  s.set_enabled(id, true, 103);
  run_for(s, 100, 30);  // 100..102 are "before" the enable time: not due either
  EXPECT_THAT(t.times, ::testing::ElementsAre(113u, 123u));
}

TEST(Scheduler, SetPeriodTakesEffectFromNow) {
  Scheduler s;
  RecordingTask t;
  const auto id = s.add(t, Period::every_ms(10), 0);
  run_for(s, 0, 25);
  s.set_period(id, Period::per_second(200), 25);
  run_for(s, 25, 16);
  EXPECT_THAT(t.times, ::testing::ElementsAre(10u, 20u, 30u, 35u, 40u));
}

TEST(Scheduler, ABacklogIsSkippedNotBurst) {
  Scheduler s;
  RecordingTask t;
  const auto id = s.add(t, Period::every_ms(5), 0);
  s.run_due(5);
  s.run_due(100);  // the loop was blocked for 95 ms
  s.run_due(101);
  s.run_due(102);
  EXPECT_THAT(t.times, ::testing::ElementsAre(5u, 100u));
  EXPECT_GT(s.skipped(id), 15u);
  run_for(s, 103, 10);
  EXPECT_THAT(t.times, ::testing::ElementsAre(5u, 100u, 105u, 110u));
}

// The case: 200 Sa/s, the loop blocked for 45 ms. The interval of a rate task is a whole
// second, but "behind" is measured in its own period (5 ms): one run at the end of the stall, the
// other 8 owed runs skipped, then back on the 5 ms grid. Not 9 runs back to back.
TEST(Scheduler, ARateTaskMoreThanAPeriodBehindSkipsTheBacklog) {
  Scheduler s;
  RecordingTask t;
  const auto id = s.add(t, Period::per_second(200), 0);
  run_for(s, 1, 10);  // runs at 5 and 10
  s.run_due(55);      // blocked from 10 to 55: runs 3..11 are owed
  run_for(s, 55, 11);
  EXPECT_THAT(t.times, ::testing::ElementsAre(5u, 10u, 55u, 60u, 65u));
  EXPECT_EQ(s.skipped(id), 8u);
  EXPECT_EQ(s.total_skipped(), 8u);
}

TEST(Scheduler, LessThanAPeriodLateIsNotASkip) {
  Scheduler s;
  RecordingTask t;
  const auto id = s.add(t, Period::per_second(200), 0);
  s.run_due(9);  // 4 ms late for the run due at 5; the one due at 10 is not due yet
  run_for(s, 10, 6);
  EXPECT_THAT(t.times, ::testing::ElementsAre(9u, 10u, 15u));
  EXPECT_EQ(s.skipped(id), 0u);
}

TEST(Scheduler, SkippingKeepsTheGridAndTheAverageRate) {
  Scheduler s;
  RecordingTask t;
  const auto id = s.add(t, Period::per_second(150), 0);
  run_for(s, 1, 500);
  s.run_due(1500);  // a 1 s stall across an interval boundary
  run_for(s, 1501, 1500);  // up to t = 3000
  // 450 slots in 3 s: the ones run plus the ones skipped, none lost or doubled.
  EXPECT_EQ(t.times.size() + s.skipped(id), 450u);
  for (std::size_t i = 1; i < t.times.size(); ++i) {
    if (t.times[i - 1] == 1500 || t.times[i] == 1500) continue;  // the late run at the stall's end
    const std::uint32_t gap = t.times[i] - t.times[i - 1];
    EXPECT_TRUE(gap == 6 || gap == 7) << "gap " << gap << " at " << t.times[i];
  }
}

// A task that takes `us` of the (fake) clock to run.
class BusyTask final : public app::Task {
 public:
  BusyTask(sim::FakeClock& c, std::uint32_t us) : clock(c), us_each(us) {}
  void run(std::uint32_t) override { clock.delay_us(us_each); }
  sim::FakeClock& clock;
  std::uint32_t us_each;
};

TEST(Scheduler, TheLongestRunOfEachTaskIsMeasured) {
  sim::FakeClock clock(0xFFFF'FFF0u);  // the microsecond counter wraps during the test
  Scheduler s(&clock);
  BusyTask quick(clock, 40), slow(clock, 650);
  const auto q = s.add(quick, Period::every_ms(5), clock.now_ms());
  const auto w = s.add(slow, Period::per_second(200), clock.now_ms());
  for (int i = 0; i < 200; ++i) {
    clock.advance_ms(1);
    s.run_due(clock.now_ms());
  }
  slow.us_each = 1200;  // one long run
  clock.advance_ms(5);
  s.run_due(clock.now_ms());
  slow.us_each = 650;
  EXPECT_EQ(s.worst_us(q), 40u);
  EXPECT_EQ(s.worst_us(w), 1200u);
  EXPECT_EQ(s.worst_us(), 1200u);
  EXPECT_EQ(s.worst_task(), w);
}

TEST(Scheduler, WithoutAClockNothingIsTimed) {
  sim::FakeClock clock;
  Scheduler s;
  BusyTask slow(clock, 650);
  s.add(slow, Period::every_ms(5), 0);
  run_for(s, 0, 20);
  EXPECT_EQ(s.worst_us(), 0u);
}

TEST(SchedulerDeadline, OnTimeWhileEveryDueRunIsWithinItsDeadline) {
  Scheduler s;
  RecordingTask fast, slow;
  s.add(fast, Period::per_second(200), 0);
  s.add(slow, Period::every_ms(1000), 0);
  for (std::uint32_t t = 0; t <= 3000; ++t) {
    EXPECT_TRUE(s.on_time(t, 50)) << "t " << t;
    s.run_due(t);
  }
  // The loop stalls: the fast task's run due at 3005 is 51 ms late at 3056.
  EXPECT_TRUE(s.on_time(3055, 50));
  EXPECT_FALSE(s.on_time(3056, 50));
  s.run_due(3056);
  EXPECT_TRUE(s.on_time(3057, 50)) << "caught up";
}

TEST(SchedulerDeadline, DisabledTasksHaveNoDeadlineAndWrapIsInvisible) {
  Scheduler s;
  RecordingTask t, off;
  const std::uint32_t start = 0xFFFF'FFF0u;
  s.add(t, Period::every_ms(10), start);
  s.add(off, Period::every_ms(1), start, false);
  EXPECT_TRUE(s.on_time(start + 20, 50));  // due at start + 10, 10 ms late (across the wrap)
  EXPECT_FALSE(s.on_time(start + 61, 50));
}

TEST(SchedulerStackGuard, AnOverwrittenCanaryStopsTheTasksAndTheWatchdogFeed) {
  Scheduler s;
  RecordingTask a, b;
  s.add(a, Period::every_ms(5), 0);
  s.add(b, Period::every_ms(5), 0);
  volatile std::uint32_t canary = 0xC0FF'EE00u;
  s.set_stack_canary(&canary, 0xC0FF'EE00u);
  run_for(s, 0, 11);
  EXPECT_TRUE(s.stack_intact());
  EXPECT_TRUE(s.on_time(11, 50));
  canary = 0x1234;  // the stack grew into it
  EXPECT_EQ(s.run_due(15), 1u) << "nothing runs after the run that found it";
  EXPECT_FALSE(s.stack_intact());
  EXPECT_FALSE(s.on_time(16, 50));
  EXPECT_EQ(b.times.size(), 2u);
}

TEST(Scheduler, TableIsBounded) {
  Scheduler s;
  RecordingTask t;
  for (std::size_t i = 0; i < Scheduler::kMaxTasks; ++i) EXPECT_EQ(s.add(t, Period::every_ms(1), 0), i);
  EXPECT_EQ(s.add(t, Period::every_ms(1), 0), Scheduler::kInvalid);
}

}  // namespace
}  // namespace magtrack::fw
