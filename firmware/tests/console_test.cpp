// The console task end to end: command bytes in, replies and frames out, against the simulated
// sensor board through the real engine, driver, sampler and scheduler.
#include "app/console.hpp"

#include <gtest/gtest.h>

#include <sstream>
#include <string>

#include "magtrack/wire.hpp"
#include "tests/console_fixture.hpp"

namespace magtrack::fw {
namespace {

class ConsoleTest : public testing::ConsoleFixture {
 protected:
  ConsoleTest() : BasicConsoleFixture(0b0011'1101) {}
};

TEST_F(ConsoleTest, IdAndMap) {
  EXPECT_EQ(command("id\r\n"), "ok magtrack-fw 0.1.0 sim k=5\r\n");
  EXPECT_EQ(command("map\n"), "ok map 0x3D k=5\r\n");
}

TEST_F(ConsoleTest, ScanFindsSensorsPluggedInLater) {
  board.populate(0xC0);
  EXPECT_EQ(command("map\n"), "ok map 0x3D k=5\r\n");
  EXPECT_EQ(command("scan\n"), "ok map 0xFD k=7\r\n");
  EXPECT_EQ(board.sensors[7]->soft_resets(), 1u);
}

TEST_F(ConsoleTest, RateChoosesTheOversamplingThatFitsThePeriod) {
  namespace ist = drivers::ist8308;
  EXPECT_EQ(command("rate 200\n"), "ok rate 200\r\n");
  EXPECT_EQ(board.sensors[0]->reg(ist::reg::kOsrCntl), ist::osr_register(ist::Osr::k4));
  EXPECT_EQ(command("rate 20\n"), "ok rate 20\r\n");
  EXPECT_EQ(board.sensors[5]->reg(ist::reg::kOsrCntl), ist::osr_register(ist::Osr::k32));
  EXPECT_EQ(sensors.conversion_ms(), 20u);
  board.sensors[2]->set_nak_data(true);
  EXPECT_EQ(command("rate 100\n"), "err rate: sensors 0x3D not all reconfigured\r\n");
}

// With the sensors taking their real conversion time (the simulated board's default), every slot at
// the maximum rate delivers; the next test shows what happens when the over-sampling does not fit.
TEST_F(ConsoleTest, TwoHundredSamplesPerSecondDeliverEveryFrame) {
  EXPECT_EQ(command("rate 200\n"), "ok rate 200\r\n");
  EXPECT_EQ(command("start\n"), "ok start\r\n");
  for (int ms = 0; ms < 1000; ++ms) {
    board.clock.advance_ms(1);
    scheduler.run_due(board.clock.now_ms());
  }
  take();
  EXPECT_EQ(sampler.stats().frames_sent, 199u);
  EXPECT_EQ(sampler.stats().sensor_failures, 0u);
}

TEST_F(ConsoleTest, OversamplingTooSlowForThePeriodLosesTheSlots) {
  EXPECT_EQ(command("rate 200\n"), "ok rate 200\r\n");
  ASSERT_FALSE(sensors.set_osr(drivers::ist8308::Osr::k32).any());  // 20 ms per measurement
  EXPECT_EQ(command("start\n"), "ok start\r\n");
  for (int ms = 0; ms < 100; ++ms) {
    board.clock.advance_ms(1);
    scheduler.run_due(board.clock.now_ms());
  }
  EXPECT_EQ(sampler.stats().frames_sent, 0u);
  EXPECT_EQ(sampler.stats().sensor_failures, 19u);
  EXPECT_EQ(sampler.stats().last_errors.not_ready, 0x3D);
}

TEST_F(ConsoleTest, ErrorsAreAnsweredNotIgnored) {
  EXPECT_EQ(command("rate 500\n"), "err out of range\r\n");
  EXPECT_EQ(command("hello\n"), "err unknown command\r\n");
  EXPECT_EQ(command(std::string(100, 'a') + "\n"), "err line too long\r\n");
  EXPECT_EQ(command("\r\n"), "");
}

TEST_F(ConsoleTest, CommandSplitAcrossPollsIsAssembled) {
  EXPECT_EQ(command("ma"), "");
  EXPECT_EQ(command("p\r\n"), "ok map 0x3D k=5\r\n");
}

TEST_F(ConsoleTest, RangeGoesToTheSensors) {
  EXPECT_EQ(command("range 200\n"), "ok range 200\r\n");
  EXPECT_EQ(board.sensors[0]->reg(drivers::ist8308::reg::kCntl4), 1);
  board.sensors[2]->set_nak_data(true);
  EXPECT_EQ(command("range 500\n"), "err range: sensors 0x04 failed\r\n");
}

// Frames already on their way were scaled with the old range: changing it mid-stream would mix
// scales under one stream, so it is refused until `stop`.
TEST_F(ConsoleTest, RangeWhileStreamingIsRefusedWithTheReason) {
  EXPECT_EQ(command("start\n"), "ok start\r\n");
  EXPECT_EQ(command("range 200\n"), "err running: range would change the scale mid-stream, stop first\r\n");
  for (const auto& s : board.sensors) {
    if (!s) continue;
    EXPECT_EQ(s->reg(drivers::ist8308::reg::kCntl4), 0x00) << "not written";
  }
  EXPECT_EQ(command("stop\n"), "ok stop\r\n");
  EXPECT_EQ(command("range 200\n"), "ok range 200\r\n");
  for (const auto& s : board.sensors) {
    if (!s) continue;
    EXPECT_EQ(s->reg(drivers::ist8308::reg::kCntl4), 0x01);
  }
}

TEST_F(ConsoleTest, StatusReportsDataOverruns) {
  EXPECT_NE(command("status\n").find(" data_overruns=0 "), std::string::npos);
  ASSERT_FALSE(sensors.trigger().any());  // two measurements, the first never read
  board.clock.advance_ms(sensors.conversion_ms());
  ASSERT_FALSE(sensors.trigger().any());
  board.clock.advance_ms(sensors.conversion_ms());
  hw::MagneticSamples out{};
  ASSERT_FALSE(sensors.read(out).any());
  const std::string status = command("status\n");
  EXPECT_NE(status.find(" data_overruns=" + std::to_string(sensors.sensor_count()) + " "), std::string::npos)
      << status;
}

TEST_F(ConsoleTest, OneShotReadAnswersWithABinaryFrame) {
  board.sensors[0]->set_field_ut(10.0, 20.0, 30.0);
  const std::string out = command("read\n");
  ASSERT_EQ(out.size(), wire::frame_size(5));
  unsigned seq = 99;
  std::int16_t xyz[15];
  std::size_t k = 0;
  ASSERT_EQ(wire::parse_frame_body(reinterpret_cast<const std::uint8_t*>(out.data()), out.size() - 1, 5, seq, xyz, k),
            wire::FrameStatus::kOk);
  EXPECT_EQ(seq, 0u);
  EXPECT_EQ(xyz[0], 66);
  EXPECT_EQ(xyz[2], 198);
}

TEST_F(ConsoleTest, StartStreamsAtTheSetRateUntilStop) {
  EXPECT_EQ(command("ascii\n"), "ok ascii\r\n");
  EXPECT_EQ(command("rate 50\n"), "ok rate 50\r\n");
  EXPECT_EQ(command("start\n"), "ok start\r\n");
  for (int ms = 0; ms < 1000; ++ms) {
    board.clock.advance_ms(1);
    scheduler.run_due(board.clock.now_ms());
  }
  const std::string stream = take();
  std::size_t lines = 0;
  for (char c : stream) lines += c == '\n' ? 1u : 0u;
  EXPECT_EQ(lines, 49u) << "50 slots in one second, the first only triggers";
  EXPECT_EQ(stream.substr(0, 2), "0 ");
  EXPECT_EQ(command("stop\n"), "ok stop\r\n");
  for (int ms = 0; ms < 100; ++ms) {
    board.clock.advance_ms(1);
    scheduler.run_due(board.clock.now_ms());
  }
  EXPECT_EQ(take(), "");
  EXPECT_EQ(command("status\n"),
            "ok status frames=49 sensor_failures=0 transport_full=0 clamped=0 last_errors=0x00 rate=50 recording=0 overruns=0 "
            "worst_task_us=0 data_overruns=0 reset=unknown fault=none\r\n");
}

// A 45 ms stall of the loop at 200 Sa/s: one slot is sampled at its end, the other 8 are skipped,
// show in `status` as overruns and in the stream as a sequence gap (not as 9 frames in a burst).
TEST_F(ConsoleTest, AStallSkipsSlotsVisiblyInsteadOfBursting) {
  EXPECT_EQ(command("ascii\n"), "ok ascii\r\n");
  EXPECT_EQ(command("rate 200\n"), "ok rate 200\r\n");
  EXPECT_EQ(command("start\n"), "ok start\r\n");
  auto run_ms = [this](int n) {
    for (int ms = 0; ms < n; ++ms) {
      board.clock.advance_ms(1);
      scheduler.run_due(board.clock.now_ms());
    }
  };
  run_ms(50);
  board.clock.advance_ms(45);  // the loop was blocked
  run_ms(50);
  std::vector<unsigned> seqs;
  std::istringstream lines(take());
  for (std::string line; std::getline(lines, line);) seqs.push_back(static_cast<unsigned>(std::stoul(line)));
  std::size_t gaps = 0;
  for (std::size_t i = 1; i < seqs.size(); ++i) {
    if (seqs[i] == seqs[i - 1] + 1) continue;
    ++gaps;
    EXPECT_EQ(seqs[i] - seqs[i - 1], 9u) << "8 slots skipped";
  }
  EXPECT_EQ(gaps, 1u);
  EXPECT_EQ(seqs.size(), (50u + 45u + 50u) / 5u - 8u - 1u) << "one line per slot sampled, the first only triggers";
  const std::string status = command("status\n");
  EXPECT_NE(status.find(" overruns=8 "), std::string::npos) << status;
}

TEST_F(ConsoleTest, StatusReportsTheLongestTaskRun) {
  struct Busy final : app::Task {
    explicit Busy(sim::FakeClock& c) : clock(c) {}
    void run(std::uint32_t) override { clock.delay_us(830); }
    sim::FakeClock& clock;
  } busy(board.clock);
  scheduler.add(busy, app::Period::every_ms(10), board.clock.now_ms());
  for (int ms = 0; ms < 30; ++ms) {
    board.clock.advance_ms(1);
    scheduler.run_due(board.clock.now_ms());
  }
  const std::string status = command("status\n");
  EXPECT_NE(status.find(" worst_task_us=830 "), std::string::npos) << status;
}

class FixedThermometer final : public hw::Thermometer {
 public:
  bool read_decicelsius(std::int32_t& t) override {
    t = value;
    return ok;
  }
  std::int32_t value = 0;
  bool ok = true;
};

TEST_F(ConsoleTest, TemperatureWhenTheBoardHasOne) {
  EXPECT_EQ(command("temp\n"), "err no temperature\r\n");
  FixedThermometer th;
  console = std::make_unique<app::Console>(app::ConsoleContext{
      transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim", &th});
  th.value = 234;
  EXPECT_EQ(command("temp\n"), "ok temp 23.4\r\n");
  th.value = -5;
  EXPECT_EQ(command("temp\n"), "ok temp -0.5\r\n");
  th.ok = false;
  EXPECT_EQ(command("temp\n"), "err no temperature\r\n");
}

class FixedVoltage final : public hw::VoltageSensor {
 public:
  bool read_millivolts(std::uint32_t& mv) override {
    mv = 3712;
    return true;
  }
};

TEST_F(ConsoleTest, SupplyVoltage) {
  EXPECT_EQ(command("supply\n"), "err no supply measurement\r\n");
  FixedVoltage v;
  console = std::make_unique<app::Console>(app::ConsoleContext{
      transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim", nullptr, nullptr, &v});
  EXPECT_EQ(command("supply\n"), "ok supply 3712 mV\r\n");
}

TEST_F(ConsoleTest, ReadWhileRunningIsRefused) {
  command("start\n");
  EXPECT_EQ(command("read\n"), "err running\r\n");
}

TEST(ConsoleNoSensors, StartIsRefused) {
  sim::SimSensorBoard board;
  drivers::Ist8308Config config;
  drivers::Ist8308Array sensors{board.i2c, board.clock, config};
  (void)sensors.init(drivers::ist8308::Range::k500uT);
  util::RingTransport<1024, 64> transport;
  app::Sampler sampler{sensors, transport};
  app::Scheduler scheduler;
  app::Console console(app::ConsoleContext{transport, board.clock, sensors, sampler, scheduler, 0, "sim"});
  const std::string cmd = "start\n";
  transport.host_send(reinterpret_cast<const std::uint8_t*>(cmd.data()), cmd.size());
  console.poll(0);
  std::string out(transport.pending(), '\0');
  transport.host_receive(reinterpret_cast<std::uint8_t*>(out.data()), out.size());
  EXPECT_EQ(out, "err no sensors\r\n");
  EXPECT_FALSE(sampler.running());
}

}  // namespace
}  // namespace magtrack::fw

namespace magtrack::fw {
namespace {

// A transport with the UART's line rate (115200 baud 8N1: 11520 B/s).
class UartLikeTransport final : public hw::ByteTransport {
 public:
  std::size_t writable() const override { return ring.writable(); }
  std::size_t write(const std::uint8_t* d, std::size_t n) override { return ring.write(d, n); }
  std::size_t read(std::uint8_t* d, std::size_t n) override { return ring.read(d, n); }
  std::uint32_t bytes_per_second() const override { return 11520; }
  std::size_t host_send(const std::uint8_t* d, std::size_t n) { return ring.host_send(d, n); }
  std::size_t host_receive(std::uint8_t* d, std::size_t n) { return ring.host_receive(d, n); }
  std::size_t pending() const { return ring.pending(); }
  util::RingTransport<8192, 256> ring;
};

class ConsoleOverUartTest : public testing::BasicConsoleFixture<UartLikeTransport> {
 protected:
  ConsoleOverUartTest() : BasicConsoleFixture(0xFF) {}
};

// 8 sensors at 200 Sa/s are 53-byte frames, 10600 B/s: 92 % of the UART, no room for replies.
TEST_F(ConsoleOverUartTest, AStreamTheLinkCannotCarryIsRefusedWithTheNumbers) {
  EXPECT_EQ(command("rate 200\n"), "ok rate 200\r\n");
  EXPECT_EQ(command("start\n"),
            "err link: 10600 B/s for 8 sensors at 200 Sa/s, over 90 % of the link's 11520 B/s: lower the rate or "
            "use USB\r\n");
  EXPECT_FALSE(sampler.running());
  EXPECT_EQ(command("rate 100\n"), "ok rate 100\r\n");
  EXPECT_EQ(command("start\n"), "ok start\r\n");
  // While streaming: a rate or a format that would not fit is refused and nothing changes.
  EXPECT_EQ(command("rate 200\n").substr(0, 20), "err link: 10600 B/s ");
  EXPECT_EQ(console->rate(), 100);
  EXPECT_EQ(command("ascii\n").substr(0, 20), "err link: 15100 B/s ");
  EXPECT_EQ(sampler.format(), app::OutputFormat::kBinary);
  EXPECT_EQ(command("stop\n").substr(0, 7), "ok stop");
}

TEST(ConsoleStreamSize, BytesPerSecondOfEachFormat) {
  EXPECT_EQ(app::Console::stream_bytes_per_second(8, 200, app::OutputFormat::kBinary), 53u * 200);
  EXPECT_EQ(app::Console::stream_bytes_per_second(1, 10, app::OutputFormat::kBinary), 11u * 10);
  EXPECT_EQ(app::Console::stream_bytes_per_second(8, 100, app::OutputFormat::kAscii), 151u * 100);
}

}  // namespace
}  // namespace magtrack::fw

namespace magtrack::fw {
namespace {

class ConsoleAfterAFaultTest : public testing::ConsoleFixture {
 protected:
  ConsoleAfterAFaultTest() : BasicConsoleFixture(0x01) {}
};

// The board passes what it found at boot (RCC_CSR, the record in backup SRAM) to the console.
TEST_F(ConsoleAfterAFaultTest, StatusNamesTheResetCauseAndTheLastFault) {
  app::FaultRecord r;
  r.kind = app::FaultKind::kUsageFault;
  r.pc = 0x0800'4F2A;
  r.cfsr = 0x0200'0000;  // DIVBYZERO
  app::seal(r);
  console = std::make_unique<app::Console>(app::ConsoleContext{transport, board.clock, sensors, sampler, scheduler,
                                                               sensor_task, "sim", nullptr, nullptr, nullptr,
                                                               "software", &r});
  const std::string status = command("status\n");
  EXPECT_NE(status.find(" reset=software fault=usagefault fault_pc=0x08004f2a fault_lr=0x00000000 "
                        "fault_cfsr=0x02000000 "),
            std::string::npos)
      << status;
  EXPECT_EQ(status.substr(status.size() - 2), "\r\n");
}

}  // namespace
}  // namespace magtrack::fw

namespace magtrack::fw {
namespace {

int g_faults = 0;
void count_fault() { ++g_faults; }

class ConsoleFaultTest : public testing::ConsoleFixture {
 protected:
  ConsoleFaultTest() : BasicConsoleFixture(0x01) {}
  void use_injector() {
    console = std::make_unique<app::Console>(app::ConsoleContext{transport, board.clock, sensors, sampler, scheduler,
                                                                 sensor_task, "sim", nullptr, nullptr, nullptr,
                                                                 nullptr, nullptr, &count_fault});
    g_faults = 0;
  }
};

// The debug command: answered, and only once the answer has left (else the reset would cut it).
TEST_F(ConsoleFaultTest, FaultIsAnsweredThenInjectedOnceTheReplyIsOut) {
  use_injector();
  transport.host_send(reinterpret_cast<const std::uint8_t*>("fault\n"), 6);
  console->poll(board.clock.now_ms());
  EXPECT_EQ(g_faults, 0);
  console->poll(board.clock.now_ms());
  EXPECT_EQ(g_faults, 0) << "the reply is still queued";
  EXPECT_EQ(take(), "ok fault: the board faults on purpose and resets\r\n");
  console->poll(board.clock.now_ms());
  EXPECT_EQ(g_faults, 0) << "one more poll for the UART's last byte";
  console->poll(board.clock.now_ms());
  EXPECT_EQ(g_faults, 1);
}

TEST_F(ConsoleFaultTest, AReplyThatNeverLeavesDoesNotHoldTheFaultForever) {
  use_injector();
  transport.host_send(reinterpret_cast<const std::uint8_t*>("fault\n"), 6);
  console->poll(board.clock.now_ms());  // takes the command
  for (int i = 0; i < 100 && g_faults == 0; ++i) console->poll(board.clock.now_ms());
  EXPECT_EQ(g_faults, 1) << "within a second of polls";
}

TEST_F(ConsoleFaultTest, BoardsWithoutFaultInjectionSaySo) {
  EXPECT_EQ(command("fault\n"), "err fault: no fault injection on this board\r\n");
}

int g_bootloader_entries = 0;
void count_bootloader_entry() { ++g_bootloader_entries; }

// `dfu`: streaming stops, the reply goes out, and only then does the board restart into the bootloader.
TEST_F(ConsoleFaultTest, DfuStopsStreamingAnswersThenEntersTheBootloader) {
  console = std::make_unique<app::Console>(app::ConsoleContext{transport, board.clock, sensors, sampler, scheduler,
                                                               sensor_task, "sim", nullptr, nullptr, nullptr, nullptr,
                                                               nullptr, nullptr, &count_bootloader_entry});
  g_bootloader_entries = 0;
  ASSERT_EQ(command("start\n"), "ok start\r\n");
  ASSERT_TRUE(sampler.running());
  transport.host_send(reinterpret_cast<const std::uint8_t*>("dfu\n"), 4);
  console->poll(board.clock.now_ms());
  EXPECT_FALSE(sampler.running()) << "no frame after the reply";
  EXPECT_EQ(g_bootloader_entries, 0);
  console->poll(board.clock.now_ms());
  EXPECT_EQ(g_bootloader_entries, 0) << "the reply is still queued";
  EXPECT_EQ(take(), "ok dfu: restarting into the ROM bootloader (USB DFU)\r\n");
  console->poll(board.clock.now_ms());
  console->poll(board.clock.now_ms());
  EXPECT_EQ(g_bootloader_entries, 1);
}

TEST_F(ConsoleFaultTest, BoardsWithoutABootloaderEntrySaySo) {
  EXPECT_EQ(command("dfu\n"), "err dfu: no bootloader entry on this board\r\n");
}

}  // namespace
}  // namespace magtrack::fw
