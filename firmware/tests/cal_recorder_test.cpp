// Calibration recording: the recorder alone on a RAM EEPROM, and the whole path (simulated sensors ->
// engine -> driver -> sampler -> recorder -> 24M01 driver -> bit-banged bus -> simulated 24M01, then
// dump -> wire frames, image -> raw bytes checked with the shared magtrack/cal_image.hpp) through the console.
#include "app/cal_recorder.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "app/console.hpp"
#include "util/ring_buffer.hpp"
#include "drivers/eeprom_24m01.hpp"
#include "magtrack/cal_image.hpp"
#include "magtrack/wire.hpp"
#include "sim/host/ram_eeprom.hpp"
#include "sim/host/sim_eeprom.hpp"
#include "sim/host/sim_sensor_board.hpp"
#include "tests/console_fixture.hpp"

namespace magtrack::fw {
namespace {

using app::CalHeader;
using app::CalRecorder;
using hw::EepromStatus;

// The image CRC computed the slow way, from the stored bytes alone (records, then the header with the
// CRC field zeroed), bit by bit: an independent check of the recorder's incremental CRC.
std::uint16_t crc_from_bytes(const std::vector<std::uint8_t>& image) {
  std::vector<std::uint8_t> order(image.begin() + 16, image.end());
  order.insert(order.end(), image.begin(), image.begin() + 16);
  order[order.size() - 2] = order[order.size() - 1] = 0;
  unsigned crc = 0xFFFF;
  for (std::uint8_t b : order) {
    crc ^= static_cast<unsigned>(b) << 8;
    for (int i = 0; i < 8; ++i) crc = (crc & 0x8000u) ? ((crc << 1) ^ 0x1021u) & 0xFFFFu : (crc << 1) & 0xFFFFu;
  }
  return static_cast<std::uint16_t>(crc);
}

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

  // The stored bytes are a valid version-2 image whose CRC covers every byte.
  const std::vector<std::uint8_t> image(ee.memory().begin(), ee.memory().begin() + 16 + 10 * 12);
  EXPECT_EQ(image[4], 2) << "version";
  cal_image::Header checked;
  ASSERT_EQ(cal_image::check_image(image.data(), image.size(), checked), cal_image::ImageStatus::kOk);
  EXPECT_EQ(checked.crc, crc_from_bytes(image));
  EXPECT_EQ(checked.count, 10);
  EXPECT_EQ(checked.temperature, -35);
  for (std::size_t byte = 0; byte < image.size(); ++byte) {  // any flipped bit is caught
    std::vector<std::uint8_t> bad = image;
    bad[byte] ^= 0x10;
    EXPECT_NE(cal_image::check_image(bad.data(), bad.size(), checked), cal_image::ImageStatus::kOk) << byte;
  }
}

TEST(CalRecorder, RecorderDoesNotReadTheEepromForItsCrc) {
  sim::RamEeprom ee(4096);
  CalRecorder rec(ee);
  CalHeader h;
  h.k = 3;
  h.sensor_map = 0x0B;
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  const std::int16_t xyz[9] = {1, -2, 3, 400, -500, 600, 8191, -8192, 0};
  for (int i = 0; i < 50; ++i) ASSERT_EQ(rec.record(xyz), EepromStatus::kOk);
  // Scribbling over a record after it was written changes the stored bytes but not the recorder's CRC.
  ee.memory()[16 + 6] ^= 0xFF;
  ASSERT_EQ(rec.finish(), EepromStatus::kOk);
  const std::vector<std::uint8_t> image(ee.memory().begin(), ee.memory().begin() + 16 + 50 * 18);
  cal_image::Header checked;
  EXPECT_EQ(cal_image::check_image(image.data(), image.size(), checked), cal_image::ImageStatus::kBadCrc);
  ee.memory()[16 + 6] ^= 0xFF;
  const std::vector<std::uint8_t> fixed(ee.memory().begin(), ee.memory().begin() + 16 + 50 * 18);
  EXPECT_EQ(cal_image::check_image(fixed.data(), fixed.size(), checked), cal_image::ImageStatus::kOk);
}

TEST(CalRecorder, ImageOfAHeaderWithoutRecordsIsValid) {
  sim::RamEeprom ee(1024);
  CalRecorder rec(ee);
  CalHeader h;
  h.k = 1;
  h.sensor_map = 0x80;
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  ASSERT_EQ(rec.finish(), EepromStatus::kOk);
  const std::vector<std::uint8_t> image(ee.memory().begin(), ee.memory().begin() + 16);
  cal_image::Header checked;
  EXPECT_EQ(cal_image::check_image(image.data(), image.size(), checked), cal_image::ImageStatus::kOk);
  EXPECT_EQ(checked.crc, crc_from_bytes(image));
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
  h.sensor_map = 0x01;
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
  h.sensor_map = 0x01;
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

  app::CalImageSender image(&rec);
  ASSERT_TRUE(image.start());
  EXPECT_EQ(image.size(), 16u + 100u * 6u);
  EXPECT_FALSE(image.step(out));
  EXPECT_FALSE(image.active());
  EXPECT_EQ(out.written, 0u);
  app::CalImageSender no_image(nullptr);
  EXPECT_FALSE(no_image.start());
}

TEST(CalImageSender, AnEepromFailureKeepsTheLengthAndSpoilsTheCrc) {
  sim::RamEeprom ee(4096);
  CalRecorder rec(ee);
  CalHeader h;
  h.k = 2;
  h.sensor_map = 0x03;
  ASSERT_EQ(rec.begin(h), EepromStatus::kOk);
  const std::int16_t xyz[6] = {1, 2, 3, 4, 5, 6};
  for (int i = 0; i < 40; ++i) ASSERT_EQ(rec.record(xyz), EepromStatus::kOk);
  ASSERT_EQ(rec.finish(), EepromStatus::kOk);
  app::CalImageSender sender(&rec);
  ASSERT_TRUE(sender.start());
  util::RingTransport<128, 64> link;
  std::vector<std::uint8_t> got;
  for (int polls = 0; polls < 100 && sender.active(); ++polls) {
    if (polls == 2) ee.fail = true;  // the EEPROM stops answering part-way through
    sender.step(link);
    std::uint8_t buf[128];
    const std::size_t n = link.host_receive(buf, sizeof buf);
    got.insert(got.end(), buf, buf + n);
  }
  EXPECT_FALSE(sender.active());
  ASSERT_EQ(got.size(), 16u + 40u * 12u);
  EXPECT_EQ(got.back(), 0) << "zeros after the failure";
  cal_image::Header checked;
  EXPECT_EQ(cal_image::check_image(got.data(), got.size(), checked), cal_image::ImageStatus::kBadCrc);
}

// ---- The whole path through the console.
// The transport is smaller than a dump: the dump must pace itself.
class RecordingTest : public testing::BasicConsoleFixture<util::RingTransport<512, 64>> {
 protected:
  RecordingTest() : BasicConsoleFixture(0x0B, &recorder) {}
  static drivers::ParallelI2cConfig eeprom_bus() {
    drivers::ParallelI2cConfig c;
    c.sda[0] = 1u << 11;
    c.scl[0] = 1u << 10;
    return c;
  }
  void SetUp() override {
    eeprom_port.attach(chip, 10, 11);
    BasicConsoleFixture::SetUp();
  }
  void run_ms(int ms) {
    for (int i = 0; i < ms; ++i) {
      board.clock.advance_ms(1);
      scheduler.run_due(board.clock.now_ms());
    }
  }

  sim::SimGpioPort eeprom_port;
  sim::SimEeprom chip{0, 2};
  const drivers::ParallelI2cConfig eeprom_bus_config = eeprom_bus();
  drivers::ParallelI2c eeprom_i2c{eeprom_port, board.delay, eeprom_bus_config};
  drivers::Eeprom24m01Config eeprom_config;
  drivers::Eeprom24m01 eeprom{eeprom_i2c, board.clock, eeprom_config};
  CalRecorder recorder{eeprom};
};

TEST_F(RecordingTest, RecordStopCalDump) {
  EXPECT_EQ(command("cal\n"), "err no recording\r\n");
  EXPECT_EQ(command("dump\n"), "err no recording\r\n");
  EXPECT_EQ(command("image\n"), "err image: no recording\r\n");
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

  // Image: "ok image bytes=N", then exactly N raw bytes, paced to the 512-byte transport; a command sent
  // meanwhile waits until the image is out.
  const std::size_t size = 16 + n * 18;
  ASSERT_GT(size, 512u);
  std::string imaged = command("image\nmap\n");
  for (int polls = 0; polls < 100; ++polls) {
    console->poll(board.clock.now_ms());
    imaged += take();
  }
  const std::string head = "ok image bytes=" + std::to_string(size) + "\r\n";
  ASSERT_EQ(imaged.substr(0, head.size()), head);
  const std::string tail = "ok map 0x0B k=3\r\n";
  ASSERT_EQ(imaged.size(), head.size() + size + tail.size());
  EXPECT_EQ(imaged.substr(head.size() + size), tail);
  const std::vector<std::uint8_t> image(imaged.begin() + static_cast<std::ptrdiff_t>(head.size()),
                                        imaged.begin() + static_cast<std::ptrdiff_t>(head.size() + size));
  cal_image::Header h;
  ASSERT_EQ(cal_image::check_image(image.data(), image.size(), h), cal_image::ImageStatus::kOk);
  EXPECT_EQ(h.crc, crc_from_bytes(image));
  EXPECT_EQ(h.k, 3);
  EXPECT_EQ(h.sensor_map, 0x0B);
  EXPECT_EQ(h.count, n);
  EXPECT_EQ(h.rate, 20);
  EXPECT_EQ(h.temperature, cal_image::kTemperatureUnknown);
  // The records are the dump's frames, byte for byte as int16 LE.
  for (std::uint32_t i = 0; i < n; ++i) {
    const auto* body = reinterpret_cast<const std::uint8_t*>(frames.data()) + i * wire::frame_size(3);
    unsigned seq = 0;
    std::int16_t xyz[9];
    std::size_t k = 0;
    ASSERT_EQ(wire::parse_frame_body(body, wire::frame_size(3) - 1, 3, seq, xyz, k), wire::FrameStatus::kOk);
    for (std::size_t j = 0; j < 9; ++j)
      EXPECT_EQ(static_cast<std::int16_t>(cal_image::get_u16(image.data() + 16 + 18 * i + 2 * j)), xyz[j]) << i;
  }
}

TEST_F(RecordingTest, RecordingStopsByItselfWhenTheEepromIsFull) {
  sim::RamEeprom tiny(16 + 5 * 18);
  CalRecorder small(tiny);
  console = std::make_unique<app::Console>(app::ConsoleContext{
      transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim", nullptr, &small});
  EXPECT_EQ(command("rate 50\n"), "ok rate 50\r\n");
  EXPECT_EQ(command("record\n"), "ok record capacity 5\r\n");
  run_ms(200);
  EXPECT_FALSE(sampler.running());
  EXPECT_EQ(sampler.stats().records, 5u);
  EXPECT_EQ(command("cal\n"), "ok cal n=5 k=3 map=0x0B range=500 rate=50 temp=none\r\n");
}

// Each record is an EEPROM write that blocks the loop: above 50 Sa/s the slots could not be kept.
TEST_F(RecordingTest, RecordAbove50SaPerSecondIsRefusedWithTheReason) {
  EXPECT_EQ(command("rate 51\n"), "ok rate 51\r\n");
  EXPECT_EQ(command("record\n"),
            "err record: at most 50 Sa/s (each record blocks for an EEPROM write), rate is 51\r\n");
  EXPECT_FALSE(sampler.running());
  EXPECT_FALSE(sampler.recording());
  EXPECT_EQ(command("rate 50\n"), "ok rate 50\r\n");
  EXPECT_EQ(command("record\n"), "ok record capacity 2000\r\n");
  EXPECT_TRUE(sampler.recording());
}

// At power-up with P0 held the board starts the recording itself: nothing is sent (an unsolicited
// "ok" line would be taken by the host as the reply to its first command).
TEST_F(RecordingTest, ARecordingStartedByTheBoardSendsNoLine) {
  ASSERT_TRUE(console->set_rate(10, board.clock.now_ms()));
  EXPECT_EQ(console->start_recording(board.clock.now_ms()).error, nullptr);
  EXPECT_TRUE(sampler.recording());
  run_ms(300);
  EXPECT_EQ(take(), "");
  EXPECT_EQ(command("stop\n"), "ok stop\r\n");
}

TEST_F(RecordingTest, NoEepromOnTheBoard) {
  console = std::make_unique<app::Console>(app::ConsoleContext{
      transport, board.clock, sensors, sampler, scheduler, sensor_task, "sim"});
  EXPECT_EQ(command("record\n"), "err no eeprom\r\n");
  EXPECT_EQ(command("dump\n"), "err no recording\r\n");
  EXPECT_EQ(command("image\n"), "err image: no recording\r\n");
}

TEST_F(RecordingTest, ImageIsRefusedWhileStreaming) {
  EXPECT_EQ(command("start\n"), "ok start\r\n");
  EXPECT_EQ(command("image\n"), "err running\r\n");
}

}  // namespace
}  // namespace magtrack::fw
