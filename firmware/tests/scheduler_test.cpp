// The cooperative scheduler against a fake millisecond clock, including the 2^32 wrap-around.
#include "app/scheduler.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstdint>
#include <vector>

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

TEST(Scheduler, TableIsBounded) {
  Scheduler s;
  RecordingTask t;
  for (std::size_t i = 0; i < Scheduler::kMaxTasks; ++i) EXPECT_EQ(s.add(t, Period::every_ms(1), 0), i);
  EXPECT_EQ(s.add(t, Period::every_ms(1), 0), Scheduler::kInvalid);
}

}  // namespace
}  // namespace magtrack::fw
