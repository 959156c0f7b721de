// Shared fixture of the console tests: the console, sampler and scheduler on the simulated sensor board
// with the given buses populated, as the board wires them, over a ring transport of the given sizes,
// optionally with a calibration recorder (no thermometer or supply divider: a test that needs one builds
// its own Console over the same parts). command() sends a line and returns what the console answered;
// take() returns whatever is waiting.
#pragma once

#include <gtest/gtest.h>

#include <memory>
#include <string>

#include "app/cal_recorder.hpp"
#include "app/console.hpp"
#include "drivers/ist8308.hpp"
#include "sim/host/sim_sensor_board.hpp"
#include "util/ring_buffer.hpp"

namespace magtrack::fw::testing {

template <class Transport = util::RingTransport<8192, 256>>
class BasicConsoleFixture : public ::testing::Test {
 protected:
  // `recorder` may be a member of the derived fixture (it is used from SetUp() on).
  explicit BasicConsoleFixture(hw::BusMask populated, app::CalRecorder* recorder = nullptr)
      : populated_(populated), recorder_(recorder) {}

  void SetUp() override {
    board.populate(populated_);
    (void)sensors.init(drivers::ist8308::Range::k500uT);
    sensor_task = scheduler.add(sampler_task, app::Period::per_second(100), 0, false);
    console = std::make_unique<app::Console>(
        app::ConsoleContext{transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim", nullptr, recorder_});
  }

  std::string command(const std::string& line) {
    transport.host_send(reinterpret_cast<const std::uint8_t*>(line.data()), line.size());
    console->poll(board.clock.now_ms());
    return take();
  }
  std::string take() {
    std::string out(transport.pending(), '\0');
    transport.host_receive(reinterpret_cast<std::uint8_t*>(out.data()), out.size());
    return out;
  }

  sim::SimSensorBoard board;
  drivers::Ist8308Config config;
  drivers::Ist8308Array sensors{board.i2c, board.clock, config};
  Transport transport;
  app::Sampler sampler{sensors, transport};
  app::SamplerTask sampler_task{sampler};
  app::Scheduler scheduler{&board.clock};
  app::Scheduler::TaskId sensor_task = 0;
  std::unique_ptr<app::Console> console;

 private:
  hw::BusMask populated_;
  app::CalRecorder* recorder_;
};
using ConsoleFixture = BasicConsoleFixture<>;

}  // namespace magtrack::fw::testing
