// FileTransport (raw byte files, pipes, paced playback) and open_file_transport's specs.
#include <gtest/gtest.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/file_transport.hpp"
#include "magtrack/recording.hpp"
#include "magtrack/wire.hpp"
#include "scratch_dir.hpp"

namespace {

using namespace magtrack;
namespace fs = std::filesystem;
using Bytes = std::vector<std::uint8_t>;
using std::chrono::microseconds;

fs::path scratch(const std::string& name) { return magtrack::testing::test_scratch("magtrack_file_transport_test_") / name; }

void write_file(const fs::path& p, const Bytes& b) {
  std::ofstream(p, std::ios::binary).write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// `n` K = 2 frames on the wire.
Bytes frames(std::size_t n) {
  Bytes out;
  std::array<std::int16_t, 6> counts{};
  std::array<std::uint8_t, wire::frame_size(2)> buf{};
  for (std::size_t i = 0; i < n; ++i) {
    for (std::size_t c = 0; c < counts.size(); ++c) counts[c] = static_cast<std::int16_t>(100 * i + c - 300);
    const std::size_t len = wire::encode_frame(static_cast<std::uint16_t>(i), counts.data(), 2, buf.data(), buf.size());
    out.insert(out.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(len));
  }
  return out;
}

Bytes drain(Transport& t, std::size_t read_size, std::size_t* reads = nullptr) {
  Bytes all;
  std::vector<std::uint8_t> buf(read_size);
  for (;;) {
    const ReadResult r = t.read(buf, microseconds(100'000));
    if (r.status == ReadStatus::kTimeout) continue;
    all.insert(all.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(r.bytes));
    if (r.status != ReadStatus::kData) {
      EXPECT_EQ(r.status, ReadStatus::kEnd);
      break;
    }
    EXPECT_GT(r.bytes, 0u);
    EXPECT_GT(r.receive_time_ns, 0u);
    if (reads != nullptr) ++*reads;
  }
  return all;
}

TEST(FileTransport, ReadsTheFileExactlyAndEnds) {
  const fs::path p = scratch("capture.bin");
  const Bytes data = frames(100);
  write_file(p, data);
  FileTransport t(p.string());
  EXPECT_FALSE(t.writable());
  EXPECT_THROW(t.write(Bytes{1}), Error);
  EXPECT_EQ(t.description(), "file:" + p.string());
  EXPECT_EQ(drain(t, 97), data);
  EXPECT_EQ(t.counters().bytes_read, data.size());
  std::array<std::uint8_t, 8> buf{};
  EXPECT_EQ(t.read(buf, microseconds(0)).status, ReadStatus::kEnd);  // stays ended
  fs::remove_all(p.parent_path());
}

TEST(FileTransport, PipeHonoursTheTimeoutAndEndsWhenTheWriterCloses) {
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  FileTransport t(fds[0], "pipe", /*owned=*/true);
  std::array<std::uint8_t, 64> buf{};
  EXPECT_EQ(t.read(buf, microseconds(2000)).status, ReadStatus::kTimeout);
  const Bytes data = frames(3);
  ASSERT_EQ(::write(fds[1], data.data(), data.size()), static_cast<ssize_t>(data.size()));
  Bytes got;
  while (got.size() < data.size()) {
    const ReadResult r = t.read(buf, microseconds(100'000));
    ASSERT_EQ(r.status, ReadStatus::kData);
    got.insert(got.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(r.bytes));
  }
  EXPECT_EQ(got, data);
  ::close(fds[1]);
  EXPECT_EQ(t.read(buf, microseconds(100'000)).status, ReadStatus::kEnd);
}

TEST(FileTransport, PacedHandsOutOneFramePerPeriod) {
  const fs::path p = scratch("paced.bin");
  Bytes data = {0x01, 0x02};  // an unaligned start: its own "frame" up to the first terminator
  const Bytes f = frames(10);
  data.insert(data.end(), f.begin(), f.end());
  data.insert(data.end(), {0x05, 0x06});  // a tail without terminator
  write_file(p, data);
  FileTransportOptions opt;
  opt.frame_rate_hz = 500.0;
  opt.read_bytes = 64;  // smaller than two frames: refills mid-stream
  FileTransport t(p.string(), opt);
  std::size_t reads = 0;
  const auto t0 = std::chrono::steady_clock::now();
  const Bytes got = drain(t, 4096, &reads);
  const auto elapsed = std::chrono::steady_clock::now() - t0;
  EXPECT_EQ(got, data);
  EXPECT_GE(elapsed, std::chrono::milliseconds(20));  // 11 terminated "frames" at 2 ms, 10 periods apart
  EXPECT_GE(reads, 12u);
}

TEST(FileTransport, ClearErrors) {
  try {
    FileTransport t("/nonexistent/capture.bin");
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/capture.bin"), std::string::npos) << e.what();
  }
  EXPECT_THROW(FileTransport(fs::temp_directory_path().string()), Error);
  FileTransportOptions bad;
  bad.frame_rate_hz = -1.0;
  EXPECT_FALSE(bad.IsValid());
}

TEST(OpenFileTransport, SpecsOpenTheRightTransport) {
  const fs::path p = scratch("spec.bin");
  const Bytes data = frames(5);
  write_file(p, data);
  EXPECT_TRUE(is_file_spec("-"));
  EXPECT_TRUE(is_file_spec("file:x"));
  EXPECT_TRUE(is_file_spec("rec:x"));
  EXPECT_FALSE(is_file_spec("usb"));
  EXPECT_EQ(open_file_transport("tcp:localhost:4000"), nullptr);
  EXPECT_THROW(open_file_transport("file:"), Error);
  EXPECT_THROW(open_file_transport("rec:"), Error);
  EXPECT_THROW(open_file_transport("rec:" + p.string()), Error);  // frames, not a recording
  auto file = open_file_transport("file:" + p.string());
  ASSERT_NE(file, nullptr);
  EXPECT_EQ(drain(*file, 1000), data);

  const fs::path rec = scratch("spec.mtrec");
  {
    RecordingWriter w(rec, {});
    ASSERT_TRUE(w.add(std::span<const std::uint8_t>(data).first(20), 111));
    ASSERT_TRUE(w.add(std::span<const std::uint8_t>(data).subspan(20), 222));
  }
  auto replay = open_file_transport("rec:" + rec.string());
  ASSERT_NE(replay, nullptr);
  EXPECT_EQ(replay->description(), "rec:" + rec.string());
  std::array<std::uint8_t, 1000> buf{};
  ReadResult r = replay->read(buf, microseconds(0));
  EXPECT_EQ(r.bytes, 20u);
  EXPECT_EQ(r.receive_time_ns, 111u);
  r = replay->read(buf, microseconds(0));
  EXPECT_EQ(r.bytes, data.size() - 20);
  EXPECT_EQ(r.receive_time_ns, 222u);
  EXPECT_EQ(replay->read(buf, microseconds(0)).status, ReadStatus::kEnd);
  fs::remove_all(p.parent_path());
}

}  // namespace
