// `filter` and `osr` through the console, against the simulated sensor board: the registers the
// sensors end up with, the limits, and per-sensor failures.
#include <gtest/gtest.h>

#include <memory>
#include <string>

#include "app/command_parser.hpp"
#include "tests/console_fixture.hpp"

namespace magtrack::fw {
namespace {

namespace ist = drivers::ist8308;

class ConsoleConfigTest : public testing::ConsoleFixture {
 protected:
  ConsoleConfigTest() : BasicConsoleFixture(0b0000'0111) {}
};

TEST_F(ConsoleConfigTest, FilterGoesToEverySensorAndSurvivesAScan) {
  EXPECT_EQ(command("filter 2\r\n"), "ok filter 2\r\n");
  for (std::size_t b = 0; b < 3; ++b) EXPECT_EQ(board.sensors[b]->reg(ist::reg::kCntl1), ist::filter_register(ist::Filter::kMiddle));
  EXPECT_EQ(sensors.filter(), ist::Filter::kMiddle);
  EXPECT_EQ(command("scan\r\n"), "ok map 0x07 k=3\r\n");  // soft reset, then the same configuration
  EXPECT_EQ(board.sensors[1]->reg(ist::reg::kCntl1), ist::filter_register(ist::Filter::kMiddle));
  EXPECT_EQ(command("FILTER 0\r\n"), "ok filter 0\r\n");
  EXPECT_EQ(board.sensors[0]->reg(ist::reg::kCntl1), 0);
}

TEST_F(ConsoleConfigTest, OversamplingSetsTheRatioUntilTheNextRate) {
  EXPECT_EQ(command("osr 16\r\n"), "ok osr 16\r\n");
  EXPECT_EQ(board.sensors[2]->reg(ist::reg::kOsrCntl), ist::osr_register(ist::Osr::k16));
  EXPECT_EQ(sensors.conversion_ms(), 10u);
  EXPECT_EQ(command("oversampling 1\r\n"), "ok osr 1\r\n");
  EXPECT_EQ(board.sensors[0]->reg(ist::reg::kOsrCntl), ist::osr_register(ist::Osr::k1));
  EXPECT_EQ(command("rate 20\r\n"), "ok rate 20\r\n");  // rate chooses again
  EXPECT_EQ(sensors.osr(), ist::Osr::k32);
}

TEST_F(ConsoleConfigTest, LimitsAndFailuresAreAnswered) {
  EXPECT_EQ(command("filter 4\r\n"), "err out of range\r\n");
  EXPECT_EQ(command("filter\r\n"), "err missing argument\r\n");
  EXPECT_EQ(command("osr 3\r\n"), "err out of range\r\n");
  EXPECT_EQ(command("osr 64\r\n"), "err out of range\r\n");
  EXPECT_EQ(command("osr x\r\n"), "err bad number\r\n");
  EXPECT_EQ(command("filter 1 2\r\n"), "err unexpected argument\r\n");
  board.sensors[1]->set_nak_data(true);
  EXPECT_EQ(command("filter 1\r\n"), "err filter: sensors 0x02 failed\r\n");
  EXPECT_EQ(sensors.filter(), ist::Filter::kOff);  // not all took it: the array keeps the old value
  EXPECT_EQ(command("osr 4\r\n"), "err osr: sensors 0x02 failed\r\n");
}

TEST(ConsoleConfigNoSensors, NoSensorsNoConfiguration) {
  sim::SimSensorBoard empty_board;  // nothing populated
  drivers::Ist8308Config config;
  drivers::Ist8308Array empty{empty_board.i2c, empty_board.clock, config};
  (void)empty.init(ist::Range::k500uT);
  util::RingTransport<1024, 256> io;
  app::Sampler s{empty, io};
  app::Scheduler sch;
  struct Idle final : app::Task {
    void run(std::uint32_t) override {}
  } idle;
  const auto id = sch.add(idle, app::Period::per_second(100), 0, false);
  app::Console c{app::ConsoleContext{io, empty_board.clock, empty, s, sch, id, "sim"}};
  const std::string line = "filter 1\r\nosr 8\r\n";
  io.host_send(reinterpret_cast<const std::uint8_t*>(line.data()), line.size());
  c.poll(0);
  std::string out(io.pending(), '\0');
  io.host_receive(reinterpret_cast<std::uint8_t*>(out.data()), out.size());
  EXPECT_EQ(out, "err no sensors\r\nerr no sensors\r\n");
}

TEST(CommandParserConfig, FilterAndOsrParse) {
  const std::string f = "filter 3";
  auto r = app::parse_command(f.data(), f.size());
  ASSERT_EQ(r.error, app::ParseError::kOk);
  EXPECT_EQ(r.command.kind, app::CommandKind::kFilter);
  EXPECT_EQ(r.command.arg, 3);
  const std::string o = "oversampling 32";
  r = app::parse_command(o.data(), o.size());
  ASSERT_EQ(r.error, app::ParseError::kOk);
  EXPECT_EQ(r.command.kind, app::CommandKind::kOsr);
  EXPECT_EQ(r.command.arg, 32);
}

}  // namespace
}  // namespace magtrack::fw
