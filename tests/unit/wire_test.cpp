// The freestanding wire codec (magtrack/wire.hpp): CRC, word mapping, frame encoding and parsing.
#include <magtrack/wire.hpp>

#include <gtest/gtest.h>

#include <array>
#include <cstdint>
#include <random>
#include <vector>

namespace wire = magtrack::wire;

namespace {

std::vector<std::int16_t> random_readings(std::mt19937& rng, std::size_t k) {
  std::uniform_int_distribution<int> d(wire::kReadingMin, wire::kReadingMax);
  std::vector<std::int16_t> xyz(3 * k);
  for (auto& v : xyz) v = static_cast<std::int16_t>(d(rng));
  return xyz;
}

}  // namespace

TEST(Crc8, CheckValue) {
  const std::uint8_t msg[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  EXPECT_EQ(wire::crc8(msg, sizeof msg), 0xF4);
  static_assert(wire::crc8(nullptr, 0) == 0);
}

TEST(Crc8, MatchesBitwiseDefinition) {
  std::mt19937 rng(1);
  for (int trial = 0; trial < 200; ++trial) {
    std::vector<std::uint8_t> data(static_cast<std::size_t>(trial));
    for (auto& b : data) b = static_cast<std::uint8_t>(rng());
    unsigned crc = 0;
    for (std::uint8_t b : data) {
      crc ^= b;
      for (int i = 0; i < 8; ++i) crc = (crc & 0x80u) ? ((crc << 1) ^ 0x07u) & 0xFFu : (crc << 1) & 0xFFu;
    }
    EXPECT_EQ(wire::crc8(data.data(), data.size()), crc);
    // Incremental use: crc8 of a split message equals crc8 of the whole.
    const std::size_t half = data.size() / 2;
    EXPECT_EQ(wire::crc8(data.data() + half, data.size() - half, wire::crc8(data.data(), half)), crc);
  }
}

// The definition, one bit at a time (independent of the sliced table code under test).
static std::uint8_t crc8_bitwise(const std::uint8_t* data, std::size_t n, unsigned crc) {
  for (std::size_t i = 0; i < n; ++i) {
    crc ^= data[i];
    for (int b = 0; b < 8; ++b) crc = (crc & 0x80u) ? ((crc << 1) ^ 0x07u) & 0xFFu : (crc << 1) & 0xFFu;
  }
  return static_cast<std::uint8_t>(crc);
}

// crc8 folds 8 bytes at a time and finishes byte by byte: every length 0..64 (every split of the two
// loops), every start offset (alignment), random bytes and every starting CRC value.
TEST(Crc8, SlicedMatchesBitwiseAtEveryLengthOffsetAndStart) {
  static constexpr std::uint8_t kCheck[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  static_assert(wire::crc8(kCheck, sizeof kCheck) == 0xF4);  // still usable at compile time
  std::mt19937 rng(7);
  std::vector<std::uint8_t> buf(64 + 8);
  for (int trial = 0; trial < 8; ++trial) {
    for (auto& b : buf) b = static_cast<std::uint8_t>(rng());
    for (std::size_t n = 0; n <= 64; ++n) {
      const std::size_t offset = static_cast<std::size_t>(trial) % 8;
      for (unsigned start = 0; start < 256; ++start)
        ASSERT_EQ(wire::crc8(buf.data() + offset, n, static_cast<std::uint8_t>(start)),
                  crc8_bitwise(buf.data() + offset, n, start))
            << "length " << n << ", offset " << offset << ", start " << start << ", trial " << trial;
    }
  }
  // All-0xFF and all-zero runs (the table's corners).
  const std::vector<std::uint8_t> ones(64, 0xFF), zeros(64, 0);
  for (std::size_t n = 0; n <= 64; ++n) {
    EXPECT_EQ(wire::crc8(ones.data(), n), crc8_bitwise(ones.data(), n, 0)) << n;
    EXPECT_EQ(wire::crc8(zeros.data(), n, 0x5A), crc8_bitwise(zeros.data(), n, 0x5A)) << n;
  }
}

TEST(Words, ReadingRoundTripsAtRangeEnds) {
  for (int v : {wire::kReadingMin, wire::kReadingMin + 1, -1, 0, 1, wire::kReadingMax - 1, wire::kReadingMax}) {
    std::uint8_t w[2] = {0, 0};
    ASSERT_TRUE(wire::put_reading(v, w)) << v;
    EXPECT_NE(w[0], 0xFF);
    EXPECT_NE(w[1], 0xFF);
    int back = 12345;
    ASSERT_TRUE(wire::get_reading(w, back)) << v;
    EXPECT_EQ(back, v);
  }
  std::uint8_t w[2] = {0, 0};
  wire::put_reading(wire::kReadingMin, w);
  EXPECT_EQ((unsigned{w[0]} << 8) | w[1], 16384u);  // 2 (v + 2^14)
  wire::put_reading(wire::kReadingMax, w);
  EXPECT_EQ((unsigned{w[0]} << 8) | w[1], 49150u);
}

TEST(Words, FieldRoundTripsAtRangeEnds) {
  for (unsigned u : {0u, 1u, 255u, 8191u, 8192u, 16382u, 16383u}) {
    std::uint8_t w[2] = {0, 0};
    ASSERT_TRUE(wire::put_field(u, w)) << u;
    unsigned back = 99999;
    ASSERT_TRUE(wire::get_field(w, back)) << u;
    EXPECT_EQ(back, u);
    int as_reading = 0;
    ASSERT_TRUE(wire::get_reading(w, as_reading));
    EXPECT_EQ(as_reading, static_cast<int>(u) - 8192);  // u travels as reading u - 8192
  }
}

TEST(Words, PutRejectsOutOfRangeAndWritesNothing) {
  for (int v : {wire::kReadingMin - 1, wire::kReadingMax + 1, -100000, 100000}) {
    std::uint8_t w[2] = {0xAA, 0xBB};
    EXPECT_FALSE(wire::put_reading(v, w)) << v;
    EXPECT_EQ(w[0], 0xAA);
    EXPECT_EQ(w[1], 0xBB);
  }
  std::uint8_t w[2] = {0xAA, 0xBB};
  EXPECT_FALSE(wire::put_field(16384u, w));
  EXPECT_FALSE(wire::put_field(0xFFFFFFFFu, w));
  EXPECT_EQ(w[0], 0xAA);
}

// All 65536 words: exactly the 16384 a sender can produce are accepted, each maps back to itself.
TEST(Words, GetAcceptsExactlyTheSendableWords) {
  int accepted = 0;
  for (unsigned word = 0; word < 65536u; ++word) {
    const std::uint8_t w[2] = {static_cast<std::uint8_t>(word >> 8), static_cast<std::uint8_t>(word & 0xFFu)};
    int v = 0;
    const bool ok = wire::get_reading(w, v);
    const bool sendable = word % 2 == 0 && word >= 16384u && word <= 49150u;
    ASSERT_EQ(ok, sendable) << word;
    if (!ok) continue;
    ++accepted;
    std::uint8_t again[2] = {0, 0};
    ASSERT_TRUE(wire::put_reading(v, again));
    EXPECT_EQ(again[0], w[0]);
    EXPECT_EQ(again[1], w[1]);
    EXPECT_NE(w[0], 0xFF);
    EXPECT_NE(w[1], 0xFF);
  }
  EXPECT_EQ(accepted, 16384);
}

TEST(Frame, SizeAndInverse) {
  EXPECT_EQ(wire::frame_size(8), 53u);
  for (std::size_t k = 1; k <= wire::kMaxSensors; ++k) EXPECT_EQ(wire::sensors_for_frame_size(wire::frame_size(k)), k);
  EXPECT_EQ(wire::sensors_for_frame_size(0), 0u);
  EXPECT_EQ(wire::sensors_for_frame_size(5), 0u);
  EXPECT_EQ(wire::sensors_for_frame_size(12), 0u);
  EXPECT_EQ(wire::sensors_for_frame_size(wire::frame_size(wire::kMaxSensors + 1)), 0u);
}

TEST(Frame, EncodeParseRoundTripRandom) {
  std::mt19937 rng(2);
  std::array<std::uint8_t, wire::frame_size(wire::kMaxSensors)> buf{};
  for (int trial = 0; trial < 2000; ++trial) {
    const std::size_t k = 1 + rng() % wire::kMaxSensors;
    const unsigned seq = static_cast<unsigned>(rng() % (3 * wire::kSeqModulo));  // wraps on encode
    const auto xyz = random_readings(rng, k);
    const std::size_t n = wire::encode_frame(seq, xyz.data(), k, buf.data(), buf.size());
    ASSERT_EQ(n, wire::frame_size(k));
    EXPECT_EQ(buf[n - 1], 0xFF);
    for (std::size_t i = 0; i + 1 < n; ++i) ASSERT_NE(buf[i], 0xFF) << "0xFF inside frame at " << i;
    unsigned seq_back = 0;
    std::size_t k_back = 0;
    std::vector<std::int16_t> back(3 * wire::kMaxSensors);
    for (std::size_t expected_k : {std::size_t{0}, k}) {
      ASSERT_EQ(wire::parse_frame_body(buf.data(), n - 1, expected_k, seq_back, back.data(), k_back),
                wire::FrameStatus::kOk);
      EXPECT_EQ(seq_back, seq % wire::kSeqModulo);
      EXPECT_EQ(k_back, k);
      EXPECT_TRUE(std::equal(xyz.begin(), xyz.end(), back.begin()));
    }
    if (k > 1) {
      EXPECT_EQ(wire::parse_frame_body(buf.data(), n - 1, k - 1, seq_back, back.data(), k_back),
                wire::FrameStatus::kWrongLength);
    }
  }
}

TEST(Frame, ExtremeReadingsNeverContain0xFF) {
  std::array<std::uint8_t, wire::frame_size(wire::kMaxSensors)> buf{};
  for (int v : {wire::kReadingMin, wire::kReadingMax, -1, 0}) {
    std::vector<std::int16_t> xyz(3 * wire::kMaxSensors, static_cast<std::int16_t>(v));
    for (unsigned seq : {0u, 16383u, 8191u, 8192u}) {
      const std::size_t n = wire::encode_frame(seq, xyz.data(), wire::kMaxSensors, buf.data(), buf.size());
      ASSERT_EQ(n, wire::frame_size(wire::kMaxSensors));
      for (std::size_t i = 0; i + 1 < n; ++i) ASSERT_NE(buf[i], 0xFF);
    }
  }
}

TEST(Frame, EncodeRejectsWhatCannotBeSent) {
  std::array<std::uint8_t, wire::frame_size(wire::kMaxSensors + 1)> buf{};
  std::vector<std::int16_t> xyz(3 * (wire::kMaxSensors + 1), 0);
  EXPECT_EQ(wire::encode_frame(0, xyz.data(), 0, buf.data(), buf.size()), 0u);
  EXPECT_EQ(wire::encode_frame(0, xyz.data(), wire::kMaxSensors + 1, buf.data(), buf.size()), 0u);
  EXPECT_EQ(wire::encode_frame(0, xyz.data(), 2, buf.data(), wire::frame_size(2) - 1), 0u);
  xyz[4] = 8192;  // one reading out of range
  EXPECT_EQ(wire::encode_frame(0, xyz.data(), 2, buf.data(), buf.size()), 0u);
  xyz[4] = -8193;
  EXPECT_EQ(wire::encode_frame(0, xyz.data(), 2, buf.data(), buf.size()), 0u);
}

TEST(Frame, ParseRejectsOutOfRangeWordsAndBadCheck) {
  std::array<std::uint8_t, wire::frame_size(3)> buf{};
  const std::int16_t xyz[9] = {1, 2, 3, -4, -5, -6, 8191, -8192, 0};
  const std::size_t n = wire::encode_frame(77, xyz, 3, buf.data(), buf.size());
  ASSERT_EQ(n, wire::frame_size(3));
  unsigned seq = 0;
  std::size_t k = 0;
  std::int16_t back[9] = {};
  // Every word position (seq, readings, check) made odd: out of range.
  for (std::size_t word = 0; word < (n - 1) / 2; ++word) {
    auto bad = buf;
    bad[2 * word + 1] ^= 1u;
    EXPECT_EQ(wire::parse_frame_body(bad.data(), n - 1, 3, seq, back, k), wire::FrameStatus::kWordOutOfRange) << word;
    bad = buf;
    bad[2 * word] = 0x20;  // high byte below 0x40: word < 16384
    EXPECT_EQ(wire::parse_frame_body(bad.data(), n - 1, 3, seq, back, k), wire::FrameStatus::kWordOutOfRange) << word;
  }
  // A valid but different reading: bad check.
  auto bad = buf;
  bad[3] = static_cast<std::uint8_t>(bad[3] + 2u);
  EXPECT_EQ(wire::parse_frame_body(bad.data(), n - 1, 3, seq, back, k), wire::FrameStatus::kBadCheck);
  // A check word that is in range but larger than any CRC: bad check.
  bad = buf;
  wire::put_field(300, bad.data() + n - 3);
  EXPECT_EQ(wire::parse_frame_body(bad.data(), n - 1, 3, seq, back, k), wire::FrameStatus::kBadCheck);
}

// The worked example in docs/protocol.md.
TEST(Frame, DocumentedExample) {
  const std::int16_t xyz[3] = {100, -200, 8191};
  std::uint8_t buf[wire::frame_size(1)] = {};
  ASSERT_EQ(wire::encode_frame(42, xyz, 1, buf, sizeof buf), 11u);
  const std::uint8_t expected[11] = {0x40, 0x54, 0x80, 0xC8, 0x7E, 0x70, 0xBF, 0xFE, 0x40, 0xF8, 0xFF};
  for (std::size_t i = 0; i < 11; ++i) EXPECT_EQ(buf[i], expected[i]) << i;
  EXPECT_EQ(wire::crc8(buf, 8), 124);
}
