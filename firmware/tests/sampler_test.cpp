// End to end on the host: simulated IST8308s -> real parallel I2C engine -> real driver -> sampler ->
// ring-buffer transport -> bytes, decoded back with the shared wire codec.
#include "app/sampler.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "drivers/ist8308.hpp"
#include "magtrack/wire.hpp"
#include "util/ring_buffer.hpp"
#include "sim/host/sim_sensor_board.hpp"

namespace magtrack::fw {
namespace {

namespace ist = drivers::ist8308;

struct Frame {
  unsigned seq = 0;
  std::vector<std::int16_t> xyz;
};

class SamplerTest : public ::testing::Test {
 protected:
  void SetUp() override {}

  void init(hw::BusMask buses) {
    board.populate(buses);
    (void)sensors.init(ist::Range::k500uT);
    ASSERT_EQ(sensors.sensor_map(), buses);
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
      if (board.sensors[b]) set_field(b, 0);
  }
  void set_field(std::size_t bus, int step) {
    board.sensors[bus]->set_field_ut(static_cast<double>(bus) * 10.0 + step, -static_cast<double>(step), 50.0);
  }

  // Splits everything sent so far at the terminators and parses every frame.
  std::vector<Frame> frames(std::size_t expected_k) {
    std::vector<std::uint8_t> bytes(transport.pending());
    transport.host_receive(bytes.data(), bytes.size());
    std::vector<Frame> out;
    std::size_t begin = 0;
    for (std::size_t i = 0; i < bytes.size(); ++i) {
      if (bytes[i] != wire::kTerminator) continue;
      Frame f;
      f.xyz.resize(3 * expected_k);
      std::size_t k = 0;
      const auto st = wire::parse_frame_body(bytes.data() + begin, i - begin, expected_k, f.seq, f.xyz.data(), k);
      EXPECT_EQ(st, wire::FrameStatus::kOk) << wire::to_string(st);
      EXPECT_EQ(k, expected_k);
      out.push_back(f);
      begin = i + 1;
    }
    EXPECT_EQ(begin, bytes.size()) << "trailing bytes after the last frame";
    return out;
  }

  // One sampling slot: 10 ms pass (the sensors finish converting), then the task runs.
  void tick(app::Sampler& s) {
    board.clock.advance_ms(10);
    s.tick();
  }
  void tick() { tick(sampler); }

  static std::int16_t counts(double ut) { return static_cast<std::int16_t>(std::lround(ut * 6.6)); }

  sim::SimSensorBoard board;
  drivers::Ist8308Config config;
  drivers::Ist8308Array sensors{board.i2c, board.clock, config};
  util::RingTransport<4096, 64> transport;
  app::Sampler sampler{sensors, transport};
};

TEST_F(SamplerTest, ContinuousFramesCarryEverySensorInMapOrderWithSequence) {
  init(0xFF);
  sampler.start();
  for (int step = 0; step < 5; ++step) {
    for (std::size_t b = 0; b < 8; ++b) set_field(b, step);
    tick();  // reads the previous slot's measurement, triggers this one
  }
  const std::vector<Frame> f = frames(8);
  ASSERT_EQ(f.size(), 4u) << "the first tick only triggers";
  for (std::size_t i = 0; i < f.size(); ++i) {
    EXPECT_EQ(f[i].seq, i);
    const int step = static_cast<int>(i);  // measured at tick i, sent at tick i + 1
    for (std::size_t b = 0; b < 8; ++b) {
      EXPECT_EQ(f[i].xyz[3 * b + 0], counts(static_cast<double>(b) * 10.0 + step)) << "frame " << i << " bus " << b;
      EXPECT_EQ(f[i].xyz[3 * b + 1], counts(-step));
      EXPECT_EQ(f[i].xyz[3 * b + 2], counts(50.0));
    }
  }
  EXPECT_EQ(sampler.stats().frames_sent, 4u);
}

TEST_F(SamplerTest, FramesHoldOnlyMappedSensors) {
  init(0b1000'0101);
  sampler.start();
  for (int i = 0; i < 3; ++i) tick();
  const std::vector<Frame> f = frames(3);
  ASSERT_EQ(f.size(), 2u);
  EXPECT_EQ(f[0].xyz[0], counts(0.0));   // bus 0
  EXPECT_EQ(f[0].xyz[3], counts(20.0));  // bus 2
  EXPECT_EQ(f[0].xyz[6], counts(70.0));  // bus 7
}

TEST_F(SamplerTest, StopEndsTheStream) {
  init(0x03);
  sampler.start();
  tick();
  tick();
  sampler.stop();
  tick();
  tick();
  EXPECT_EQ(frames(2).size(), 1u);
}

TEST_F(SamplerTest, FailingSensorCostsItsSlotAndShowsAsASequenceGap) {
  init(0x0F);
  sampler.start();
  tick();                        // triggers slot 0
  tick();                        // sends seq 0, triggers slot 1
  board.sensors[2]->set_nak_data(true);
  tick();                        // slot 1 lost (bus 2 NAKs the read); slot 2 trigger fails on bus 2
  tick();                        // slot 2 lost (bus 2 NAKs again)
  board.sensors[2]->set_nak_data(false);
  tick();                        // slot 3 lost: bus 2 was not triggered, its unread data are stale
  tick();                        // sends seq 4
  const std::vector<Frame> f = frames(4);
  ASSERT_EQ(f.size(), 2u);
  EXPECT_EQ(f[0].seq, 0u);
  EXPECT_EQ(f[1].seq, 4u);
  EXPECT_EQ(sampler.stats().sensor_failures, 3u);
  EXPECT_EQ(sampler.stats().last_errors.not_ready, 0x04);
}

TEST_F(SamplerTest, FullTransportDropsWholeFramesOnly) {
  init(0xFF);
  util::RingTransport<128, 16> small;  // room for two 53-byte frames
  app::Sampler s(sensors, small);
  s.start();
  for (int i = 0; i < 5; ++i) tick(s);
  EXPECT_EQ(s.stats().frames_sent, 2u);
  EXPECT_EQ(s.stats().transport_full, 2u);
  EXPECT_EQ(small.pending(), 2 * wire::frame_size(8));
}

TEST_F(SamplerTest, ReadingsBeyondTheWireRangeAreClamped) {
  init(0x01);
  ASSERT_FALSE(sensors.set_range(ist::Range::k200uT).any());
  board.sensors[0]->set_field_ut(199.0, -199.0, 0.0);  // 2627 counts: in range
  ASSERT_TRUE(sampler.read_once(board.clock));
  auto f = frames(1);
  ASSERT_EQ(f.size(), 1u);
  EXPECT_EQ(f[0].xyz[0], 2627);
  EXPECT_EQ(f[0].xyz[1], -2627);
  EXPECT_EQ(sampler.stats().clamped, 0u);

  board.sensors[0]->set_raw_counts(9000, -20000, 8191);
  ASSERT_TRUE(sampler.read_once(board.clock));
  f = frames(1);
  ASSERT_EQ(f.size(), 1u);
  EXPECT_EQ(f[0].xyz[0], wire::kReadingMax);
  EXPECT_EQ(f[0].xyz[1], wire::kReadingMin);
  EXPECT_EQ(f[0].xyz[2], 8191);
  EXPECT_EQ(sampler.stats().clamped, 2u);
}

// A tick that ran 2 ms late (another task, a host that did not schedule QEMU) is followed by the next
// on the time grid, 3 ms later at 200 Sa/s: sooner than the 5 ms conversion. The read waits out the
// remaining 2 ms (and no more) instead of finding the sensors not ready and losing the frame. A read
// further ahead of the conversion than the bound does not wait: that slot is lost, the loop not stalled.
TEST_F(SamplerTest, ATickThatComesEarlyWaitsForTheConversionAndKeepsItsFrame) {
  init(0xFF);
  ASSERT_EQ(sensors.conversion_ms(), 5u) << "OSR 8 after init";
  sampler.start();
  tick();  // triggers
  tick();  // a frame
  board.clock.advance_ms(3);
  std::uint32_t before_us = board.clock.now_us();
  sampler.tick();
  EXPECT_EQ(board.clock.now_us() - before_us, 2000u) << "the rest of the conversion, no more";
  tick();
  EXPECT_EQ(sampler.stats().sensor_failures, 0u);
  const std::vector<Frame> f = frames(8);
  ASSERT_EQ(f.size(), 3u);
  for (std::size_t i = 0; i < f.size(); ++i) EXPECT_EQ(f[i].seq, i) << "no gap";
  // On time: nothing is waited.
  board.clock.advance_ms(10);
  before_us = board.clock.now_us();
  sampler.tick();
  EXPECT_EQ(board.clock.now_us() - before_us, 0u);
  // 4 ms early (1 ms after the trigger): more than the bound is left, so the slot is lost at once.
  board.clock.advance_ms(1);
  before_us = board.clock.now_us();
  sampler.tick();
  EXPECT_EQ(board.clock.now_us() - before_us, 0u);
  EXPECT_EQ(sampler.stats().sensor_failures, 1u);
  EXPECT_EQ(sampler.stats().last_errors.not_ready, 0xFF);
}

TEST_F(SamplerTest, OneShotReadWaitsForTheConversion) {
  init(0x03);
  const std::uint32_t before = board.clock.now_ms();
  ASSERT_TRUE(sampler.read_once(board.clock));
  EXPECT_GE(board.clock.now_ms() - before, 5u) << "OSR 8: 200 Sa/s at most, 5 ms per measurement";
  EXPECT_EQ(frames(2).size(), 1u);
}

TEST_F(SamplerTest, AsciiFormatIsOneDecimalLinePerFrame) {
  init(0x03);
  board.sensors[1]->set_field_ut(-10.0, 0.0, 1.0);
  sampler.set_format(app::OutputFormat::kAscii);
  ASSERT_TRUE(sampler.read_once(board.clock));
  std::string text(transport.pending(), '\0');
  transport.host_receive(reinterpret_cast<std::uint8_t*>(text.data()), text.size());
  EXPECT_EQ(text, "0 0 0 330 -66 0 7\r\n");
}

TEST_F(SamplerTest, SequenceWrapsAtTheWireModulo) {
  init(0x01);
  for (unsigned i = 0; i < wire::kSeqModulo + 2; ++i) {
    ASSERT_TRUE(sampler.read_once(board.clock));
    std::uint8_t sink[64];
    while (transport.host_receive(sink, sizeof sink) != 0) {
    }
  }
  EXPECT_EQ(sampler.next_seq(), 2u);
}

TEST(RingBuffer, FifoOrderAcrossWrapAndBoundedCapacity) {
  util::RingBuffer<8> rb;
  const std::uint8_t a[] = {1, 2, 3, 4, 5, 6};
  EXPECT_EQ(rb.push(a, 6), 6u);
  std::uint8_t out[8] = {};
  EXPECT_EQ(rb.pop(out, 4), 4u);
  EXPECT_EQ(rb.push(a, 6), 6u);
  EXPECT_EQ(rb.push(a, 1), 0u) << "full";
  EXPECT_EQ(rb.size(), 8u);
  EXPECT_EQ(rb.pop(out, 8), 8u);
  const std::uint8_t expected[] = {5, 6, 1, 2, 3, 4, 5, 6};
  EXPECT_EQ(std::memcmp(out, expected, 8), 0);
  EXPECT_TRUE(rb.empty());
}

}  // namespace
}  // namespace magtrack::fw
