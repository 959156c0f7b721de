// The firmware application on the simulated board, driven only through its byte stream, as a host
// program would: commands in, replies and frames out.
#include "sim/host/host_board.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "magtrack/cal_image.hpp"
#include "magtrack/wire.hpp"
#include "util/ring_buffer.hpp"

namespace magtrack::fw {
namespace {

class HostBoardTest : public ::testing::Test {
 protected:
  // Nothing before the host's first command (no banner: see HostBoard's constructor).
  void SetUp() override {
    std::uint8_t buf[256];
    ASSERT_EQ(io.host_receive(buf, sizeof buf), 0u);
  }

  std::string run(const std::string& input, std::uint32_t ms) {
    io.host_send(reinterpret_cast<const std::uint8_t*>(input.data()), input.size());
    std::string out;
    for (std::uint32_t i = 0; i < ms; ++i) {
      host.step(++now);
      std::uint8_t buf[256];
      for (std::size_t n; (n = io.host_receive(buf, sizeof buf)) != 0;) out.append(reinterpret_cast<char*>(buf), n);
    }
    return out;
  }

  util::RingTransport<4096, 256> io;
  sim::RotatingFieldFeed feed;
  sim::HostBoard host{io, 0b0111'0111, feed};
  std::uint32_t now = 0;
};

TEST_F(HostBoardTest, AnswersLikeTheBoard) {
  EXPECT_EQ(run("id\r\nmap\r\n", 20), "ok magtrack-fw 0.1.0 sim k=6\r\nok map 0x77 k=6\r\n");
}

// The simulated thermometer: absent until set (the console's refusal), then its start value plus the
// ramp times the board's seconds, answered while frames stream too. As on the real board the console
// answers with the temperature task's latest reading (every 100 ms).
TEST_F(HostBoardTest, ThermometerIsAbsentUntilSetThenFollowsItsRamp) {
  EXPECT_EQ(run("temp\r\n", 20), "err no temperature\r\n");
  host.thermometer().set(21.5, 1.0);  // now = 20 ms
  EXPECT_EQ(run("temp\r\n", 20), "err no temperature\r\n") << "not read by the task yet";
  run("", 60);  // the task reads it at 100 ms: 21.6 C
  EXPECT_EQ(run("temp\r\n", 20), "ok temp 21.6\r\n");
  run("", 1880);  // 2000 ms: 23.5 C
  EXPECT_EQ(run("temp\r\n", 10), "ok temp 23.5\r\n");
  host.thermometer().set(-3.0, -1.0);  // 2010 ms
  run("", 100);                        // read at 2100 ms: -5.1 C
  const std::string out = run("start\r\ntemp\r\n", 100);
  EXPECT_EQ(out.substr(0, 10), "ok start\r\n");
  EXPECT_NE(out.find("ok temp -5.1\r\n"), std::string::npos);
}

TEST_F(HostBoardTest, StreamsDecodableFramesOfTheFeedsField) {
  const std::string out = run("rate 50\r\nstart\r\n", 1000);
  const std::string head = "ok rate 50\r\nok start\r\n";
  ASSERT_EQ(out.substr(0, head.size()), head);
  const std::string frames = out.substr(head.size());
  const std::size_t size = wire::frame_size(6);
  ASSERT_EQ(frames.size() % size, 0u);
  EXPECT_GE(frames.size() / size, 47u);
  for (std::size_t f = 0; f < frames.size() / size; ++f) {
    const auto* p = reinterpret_cast<const std::uint8_t*>(frames.data()) + f * size;
    unsigned seq = 0;
    std::int16_t xyz[18];
    std::size_t k = 0;
    ASSERT_EQ(wire::parse_frame_body(p, size - 1, 6, seq, xyz, k), wire::FrameStatus::kOk);
    EXPECT_EQ(seq, f);
    for (std::size_t s = 0; s < 6; ++s) {
      const double bx = xyz[3 * s] / 6.6, by = xyz[3 * s + 1] / 6.6, bz = xyz[3 * s + 2] / 6.6;
      EXPECT_NEAR(std::hypot(bx, by - 20.0), 5.0, 0.3) << "frame " << f << " sensor " << s;
      EXPECT_NEAR(bz, -42.0, 0.2);
    }
  }
}

TEST_F(HostBoardTest, RecordsAndDumpsCalibrationData) {
  EXPECT_EQ(run("rate 20\r\nrecord\r\n", 10), "ok rate 20\r\nok record capacity 2000\r\n");
  run("", 1000);
  const std::string out = run("stop\r\ncal\r\n", 20);
  const std::string head = "ok stop\r\nok cal n=";
  ASSERT_EQ(out.substr(0, head.size()), head);
  const int n = std::stoi(out.substr(head.size()));
  EXPECT_GE(n, 19);
  EXPECT_LE(n, 20);
  EXPECT_NE(out.find(" k=6 map=0x77 range=500 rate=20 "), std::string::npos) << out;

  // The image, as a host downloads it: one line, then exactly the promised bytes, a valid image.
  const std::string img = run("image\r\n", 200);
  const std::string line = "ok image bytes=" + std::to_string(16 + 36 * n) + "\r\n";
  ASSERT_EQ(img.substr(0, line.size()), line);
  ASSERT_EQ(img.size(), line.size() + 16 + 36 * static_cast<std::size_t>(n));
  const auto* bytes = reinterpret_cast<const std::uint8_t*>(img.data()) + line.size();
  cal_image::Header h;
  ASSERT_EQ(cal_image::check_image(bytes, img.size() - line.size(), h), cal_image::ImageStatus::kOk);
  EXPECT_EQ(h.k, 6);
  EXPECT_EQ(h.sensor_map, 0x77);
  EXPECT_EQ(h.count, n);
  EXPECT_EQ(h.rate, 20);
  // The feed's field: (0, 20, -42) uT plus a rotating 5 uT, at 6.6 LSB/uT.
  for (int r = 0; r < n; ++r)
    for (int s = 0; s < 6; ++s) {
      const auto z = static_cast<std::int16_t>(cal_image::get_u16(bytes + 16 + 36 * r + 6 * s + 4));
      EXPECT_NEAR(z / 6.6, -42.0, 0.2) << r << " " << s;
    }
}

}  // namespace
}  // namespace magtrack::fw
