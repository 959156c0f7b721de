// Calibration recording: the recorder alone on a RAM EEPROM, and the whole path (simulated sensors ->
// engine -> driver -> sampler -> recorder -> 24M01 driver -> bit-banged bus -> simulated 24M01, then
// dump -> wire frames) through the console.
#include "app/cal_recorder.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "app/console.hpp"
#include "util/ring_buffer.hpp"
#include "drivers/eeprom_24m01.hpp"
#include "magtrack/wire.hpp"
#include "sim/ram_eeprom.hpp"
#include "sim/sim_eeprom.hpp"
#include "sim/sim_sensor_board.hpp"

namespace magtrack::fw {
namespace {

using app::CalHeader;
using app::CalRecorder;
using hw::EepromStatus;

TEST(CalRecorder, RecordsFinishesAndReadsBack) {
  sim::RamEeprom ee(4096);
  CalRecorder rec(ee);
  CalHeader h;
  h.k = 2;
  h.sensor_map = 0x05;
  h.range = 1;
  h.rate = 20;
  h.temperature = -35;
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  EXPECT_EQ(rec.capacity(), (4096 - 16) / 12);
  for (std::int16_t i = 0; i < 10; ++i) {
    const std::int16_t xyz[6] = {i, static_cast<std::int16_t>(-i), 8191, -8192, 0, static_cast<std::int16_t>(i * 100)};
    ASSERT_EQ(rec.record(xyz), EepromStatus::kOk);
  }
  CalHeader loaded;
  EXPECT_FALSE(rec.load(loaded)) << "not valid before finish()";
  ASSERT_EQ(rec.finish(), EepromStatus::kOk);
  ASSERT_TRUE(rec.load(loaded));
  EXPECT_EQ(loaded.count, 10);
  EXPECT_EQ(loaded.k, 2);
  EXPECT_EQ(loaded.sensor_map, 0x05);
  EXPECT_EQ(loaded.range, 1);
  EXPECT_EQ(loaded.rate, 20);
  EXPECT_EQ(loaded.temperature, -35);
  std::int16_t xyz[6];
  ASSERT_EQ(rec.read_record(loaded, 7, xyz), EepromStatus::kOk);
  EXPECT_EQ(xyz[0], 7);
  EXPECT_EQ(xyz[1], -7);
  EXPECT_EQ(xyz[3], -8192);
  EXPECT_EQ(xyz[5], 700);
  EXPECT_EQ(rec.read_record(loaded, 10, xyz), EepromStatus::kOutOfRange);
}

TEST(CalRecorder, CapacityIsTheSmallerOfTheEepromAnd2000) {
  sim::RamEeprom big(128 * 1024);
  CalRecorder rec(big);
  CalHeader h;
  h.k = 8;
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  EXPECT_EQ(rec.capacity(), 2000) << "2000 x 48 B = 96 KB fits in 128 KB";
  sim::RamEeprom small(16 + 3 * 48 + 10);
  CalRecorder rec2(small);
  ASSERT_EQ(rec2.begin(h), EepromStatus::kOk);
  EXPECT_EQ(rec2.capacity(), 3);
  const std::int16_t xyz[24] = {};
  for (int i = 0; i < 3; ++i) ASSERT_EQ(rec2.record(xyz), EepromStatus::kOk);
  EXPECT_TRUE(rec2.full());
  EXPECT_EQ(rec2.record(xyz), EepromStatus::kOutOfRange);
}

TEST(CalRecorder, NewRecordingInvalidatesTheOldOneAndErrorsAreReturned) {
  sim::RamEeprom ee(1024);
  CalRecorder rec(ee);
  CalHeader h;
  h.k = 1;
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  ASSERT_EQ(rec.finish(), EepromStatus::kOk);
  CalHeader loaded;
  ASSERT_TRUE(rec.load(loaded));
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  EXPECT_FALSE(rec.load(loaded));
  ee.fail = true;
  const std::int16_t xyz[3] = {1, 2, 3};
  EXPECT_EQ(rec.record(xyz), EepromStatus::kBusError);
  EXPECT_EQ(rec.finish(), EepromStatus::kBusError);
  h.k = 0;
  EXPECT_EQ(rec.begin(h), EepromStatus::kOutOfRange);
}

class UnpluggableTransport final : public hw::ByteTransport {
 public:
  std::size_t writable() const override { return 64; }
  std::size_t write(const std::uint8_t*, std::size_t n) override {
    written += n;
    return n;
  }
  std::size_t read(std::uint8_t*, std::size_t) override { return 0; }
  bool connected() const override { return plugged; }
  std::size_t written = 0;
  bool plugged = true;
};

TEST(CalDumper, EndsWhenTheTransportDisconnects) {
  sim::RamEeprom ee(4096);
  CalRecorder rec(ee);
  CalHeader h;
  h.k = 1;
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  const std::int16_t xyz[3] = {1, 2, 3};
  for (int i = 0; i < 100; ++i) ASSERT_EQ(rec.record(xyz), EepromStatus::kOk);
  ASSERT_EQ(rec.finish(), EepromStatus::kOk);
  app::CalDumper dump(&rec);
  ASSERT_TRUE(dump.start());
  UnpluggableTransport out;
  out.plugged = false;
  EXPECT_FALSE(dump.step(out));
  EXPECT_FALSE(dump.active());
  EXPECT_EQ(out.written, 0u);
  app::CalDumper none(nullptr);
  EXPECT_FALSE(none.start());
}

// ---- The whole path through the console.
class RecordingTest : public ::testing::Test {
 protected:
  static drivers::ParallelI2cConfig eeprom_bus() {
    drivers::ParallelI2cConfig c;
    c.sda[0] = 1u << 11;
    c.scl[0] = 1u << 10;
    return c;
  }
  void SetUp() override {
    eeprom_port.attach(chip, 10, 11);
    board.populate(0x0B);
    (void)sensors.init(drivers::ist8308::Range::k500uT);
    sensor_task = scheduler.add(task, app::Period::per_second(100), 0, false);
    console = std::make_unique<app::Console>(app::ConsoleContext{
        transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim", nullptr, &recorder});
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
  void run_ms(int ms) {
    for (int i = 0; i < ms; ++i) {
      board.clock.advance_ms(1);
      scheduler.run_due(board.clock.now_ms());
    }
  }
  struct SensorTask final : app::Task {
    explicit SensorTask(app::Sampler& s) : sampler(s) {}
    void run(std::uint32_t) override { sampler.tick(); }
    app::Sampler& sampler;
  };

  sim::SimSensorBoard board;
  drivers::Ist8308Config config;
  drivers::Ist8308Array sensors{board.i2c, board.clock, config};
  sim::SimGpioPort eeprom_port;
  sim::SimEeprom chip{0, 2};
  const drivers::ParallelI2cConfig eeprom_bus_config = eeprom_bus();
  drivers::ParallelI2c eeprom_i2c{eeprom_port, board.delay, eeprom_bus_config};
  drivers::Eeprom24m01Config eeprom_config;
  drivers::Eeprom24m01 eeprom{eeprom_i2c, board.clock, eeprom_config};
  CalRecorder recorder{eeprom};
  util::RingTransport<512, 64> transport;  // smaller than a dump: the dump must pace itself
  app::Sampler sampler{sensors, transport};
  SensorTask task{sampler};
  app::Scheduler scheduler;
  app::Scheduler::TaskId sensor_task = 0;
  std::unique_ptr<app::Console> console;
};

TEST_F(RecordingTest, RecordStopCalDump) {
  EXPECT_EQ(command("cal\n"), "err no recording\r\n");
  EXPECT_EQ(command("dump\n"), "err no recording\r\n");
  EXPECT_EQ(command("rate 20\n"), "ok rate 20\r\n");
  EXPECT_EQ(command("record\n"), "ok record capacity 2000\r\n");
  for (int step = 0; step < 30; ++step) {
    for (std::size_t b : {0u, 1u, 3u})
      board.sensors[b]->set_field_ut(static_cast<double>(step), static_cast<double>(b), -20.0);
    run_ms(50);  // one slot at 20 Sa/s
  }
  EXPECT_EQ(take(), "") << "recording sends nothing";
  EXPECT_EQ(command("stop\n"), "ok stop\r\n");
  const std::uint32_t n = sampler.stats().records;
  EXPECT_GE(n, 28u);
  EXPECT_EQ(command("cal\n"), "ok cal n=" + std::to_string(n) + " k=3 map=0x0B range=500 rate=20 temp=none\r\n");

  // Dump: an info line, then n frames; the transport holds only a few at a time.
  std::string dumped = command("dump\n");
  for (int polls = 0; polls < 100 && console != nullptr; ++polls) {
    console->poll(board.clock.now_ms());
    dumped += take();
  }
  const std::string info = "ok cal n=" + std::to_string(n) + " k=3 map=0x0B range=500 rate=20 temp=none\r\n";
  ASSERT_EQ(dumped.substr(0, info.size()), info);
  const std::string frames = dumped.substr(info.size());
  ASSERT_EQ(frames.size(), n * wire::frame_size(3));
  for (std::uint32_t i = 0; i < n; ++i) {
    const auto* body = reinterpret_cast<const std::uint8_t*>(frames.data()) + i * wire::frame_size(3);
    unsigned seq = 0;
    std::int16_t xyz[9];
    std::size_t k = 0;
    ASSERT_EQ(wire::parse_frame_body(body, wire::frame_size(3) - 1, 3, seq, xyz, k), wire::FrameStatus::kOk);
    EXPECT_EQ(seq, i);
    // Record i was measured in slot i, i.e. with the field set at step i.
    EXPECT_EQ(xyz[0], static_cast<std::int16_t>(std::lround(static_cast<double>(i) * 6.6))) << i;
    EXPECT_EQ(xyz[4], 7);    // bus 1: y = 1 uT
    EXPECT_EQ(xyz[7], 20);   // bus 3: y = 3 uT
    EXPECT_EQ(xyz[8], -132);
  }
  EXPECT_EQ(command("map\n"), "ok map 0x0B k=3\r\n") << "commands work again after the dump";
}

TEST_F(RecordingTest, RecordingStopsByItselfWhenTheEepromIsFull) {
  sim::RamEeprom tiny(16 + 5 * 18);
  CalRecorder small(tiny);
  console = std::make_unique<app::Console>(app::ConsoleContext{
      transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim", nullptr, &small});
  EXPECT_EQ(command("record\n"), "ok record capacity 5\r\n");
  run_ms(200);
  EXPECT_FALSE(sampler.running());
  EXPECT_EQ(sampler.stats().records, 5u);
  EXPECT_EQ(command("cal\n"), "ok cal n=5 k=3 map=0x0B range=500 rate=100 temp=none\r\n");
}

TEST_F(RecordingTest, NoEepromOnTheBoard) {
  console = std::make_unique<app::Console>(app::ConsoleContext{
      transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim"});
  EXPECT_EQ(command("record\n"), "err no eeprom\r\n");
  EXPECT_EQ(command("dump\n"), "err no recording\r\n");
}

}  // namespace
}  // namespace magtrack::fw
