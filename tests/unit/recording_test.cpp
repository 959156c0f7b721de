// Recording format: round trip, the writer's buffering and failure behaviour (a sink that fills up,
// /dev/full), the reader on every truncation and on damage anywhere, and the replay transport.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/recording.hpp"
#include "scratch_dir.hpp"

namespace {

using namespace magtrack;
namespace fs = std::filesystem;
using Bytes = std::vector<std::uint8_t>;

struct Chunk {
  Bytes bytes;
  std::uint64_t time = 0;
  friend bool operator==(const Chunk&, const Chunk&) = default;
};

// Keeps what is written in memory; refuses bytes beyond `capacity` like a full disk (a partial write,
// then ENOSPC).
class MemorySink final : public RecordingSink {
 public:
  MemorySink(Bytes* out, std::size_t capacity) : out_(out), capacity_(capacity) {}
  std::size_t write(std::span<const std::uint8_t> bytes, std::string* error) noexcept override {
    const std::size_t room = capacity_ - std::min(capacity_, out_->size());
    const std::size_t n = std::min(room, bytes.size());
    out_->insert(out_->end(), bytes.begin(), bytes.begin() + static_cast<std::ptrdiff_t>(n));
    if (n < bytes.size()) *error = "No space left on device";
    return n;
  }
  bool sync(std::string*) noexcept override { return true; }
  std::string description() const override { return "memory"; }

 private:
  Bytes* out_;
  std::size_t capacity_;
};

fs::path scratch(const std::string& name) { return magtrack::testing::test_scratch("magtrack_recording_test_") / name; }

RecordingMetadata sample_metadata() {
  RecordingMetadata m;
  m.device_id = "magtrack-fw 0.3.0 serial 3A0041 K=8";
  m.transport = "usb 1209:4d54 serial 3A0041";
  m.geometry_json = R"({"name":"test","sensors":[]})";
  m.calibration_json = R"({"format":"magtrack-calibration"})";
  m.software = "recording_test";
  m.note = "unit test";
  m.start_unix_ns = 1'765'000'000'000'000'000;
  m.start_steady_ns = 123'456'789;
  return m;
}

// Chunks of 1..80 bytes (any byte values, 0xFF too) with increasing times.
std::vector<Chunk> sample_chunks(std::size_t n, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::vector<Chunk> chunks(n);
  std::uint64_t t = 1'000'000;
  for (Chunk& c : chunks) {
    c.bytes.resize(1 + rng() % 80);
    for (auto& b : c.bytes) b = static_cast<std::uint8_t>(rng());
    t += 1 + rng() % 5'000'000;
    c.time = t;
  }
  return chunks;
}

Bytes write_memory(const std::vector<Chunk>& chunks, const RecordingMetadata& m, bool with_event = true) {
  Bytes file;
  {
    RecordingWriter w(std::make_unique<MemorySink>(&file, SIZE_MAX), m);
    for (std::size_t i = 0; i < chunks.size(); ++i) {
      EXPECT_TRUE(w.add(chunks[i].bytes, chunks[i].time));
      if (with_event && i == chunks.size() / 2) {
        EXPECT_TRUE(w.add_event("reconnected", chunks[i].time));
      }
    }
    EXPECT_TRUE(w.close());
  }
  return file;
}

std::vector<Chunk> read_chunks(RecordingReader& r) {
  std::vector<Chunk> out;
  RecordingChunk c;
  while (r.next(c)) out.push_back({Bytes(c.bytes.begin(), c.bytes.end()), c.receive_time_ns});
  return out;
}

// An independent CRC-32C (bitwise), to build files by hand from docs/recording.md.
std::uint32_t crc32c_bitwise(const std::uint8_t* p, std::size_t n, std::uint32_t crc = 0) {
  crc = ~crc;
  for (std::size_t i = 0; i < n; ++i) {
    crc ^= p[i];
    for (int b = 0; b < 8; ++b) crc = (crc & 1u) != 0 ? (crc >> 1) ^ 0x82F63B78u : crc >> 1;
  }
  return ~crc;
}
void put_le(Bytes& b, std::uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) b.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}
Bytes hand_header(std::uint16_t major, std::uint16_t minor, const Bytes& fields) {
  Bytes h{0x89, 'M', 'T', 'R', 'E', 'C', '\r', '\n'};
  put_le(h, major, 2);
  put_le(h, minor, 2);
  put_le(h, fields.size(), 4);
  h.insert(h.end(), fields.begin(), fields.end());
  put_le(h, crc32c_bitwise(h.data(), h.size()), 4);
  return h;
}
void hand_record(Bytes& f, char type, const Bytes& payload, std::uint64_t time) {
  Bytes head{'M', 'T', 'R', static_cast<std::uint8_t>(type)};
  put_le(head, payload.size(), 4);
  put_le(head, time, 8);
  const std::uint32_t head_crc = crc32c_bitwise(head.data(), head.size());
  const std::uint32_t crc = crc32c_bitwise(payload.data(), payload.size(), crc32c_bitwise(head.data(), head.size()));
  f.insert(f.end(), head.begin(), head.end());
  put_le(f, head_crc, 4);
  f.insert(f.end(), payload.begin(), payload.end());
  put_le(f, crc, 4);
}

// Record boundaries of a well-formed file (offsets where a record ends), from the layout.
std::vector<std::size_t> record_ends(const Bytes& f, std::size_t* header_size) {
  auto u32 = [&](std::size_t i) {
    return std::size_t{f[i]} | std::size_t{f[i + 1]} << 8 | std::size_t{f[i + 2]} << 16 | std::size_t{f[i + 3]} << 24;
  };
  std::size_t at = 16 + u32(12) + 4;
  *header_size = at;
  std::vector<std::size_t> ends;
  while (at < f.size()) {
    const std::size_t n = u32(at + 4);
    at += 24 + n;
    ends.push_back(at);
  }
  EXPECT_EQ(at, f.size());
  return ends;
}

TEST(Crc32c, CheckValueOfTheBitwiseReference) {
  const char* s = "123456789";
  EXPECT_EQ(crc32c_bitwise(reinterpret_cast<const std::uint8_t*>(s), 9), 0xE3069283u);
}

TEST(Recording, RoundTripKeepsBytesTimesAndMetadata) {
  const std::vector<Chunk> chunks = sample_chunks(200, 1);
  const RecordingMetadata m = sample_metadata();
  const Bytes file = write_memory(chunks, m);
  RecordingReader r{std::span<const std::uint8_t>(file)};
  EXPECT_EQ(r.metadata().device_id, m.device_id);
  EXPECT_EQ(r.metadata().transport, m.transport);
  EXPECT_EQ(r.metadata().geometry_json, m.geometry_json);
  EXPECT_EQ(r.metadata().calibration_json, m.calibration_json);
  EXPECT_EQ(r.metadata().software, m.software);
  EXPECT_EQ(r.metadata().note, m.note);
  EXPECT_EQ(r.metadata().start_unix_ns, m.start_unix_ns);
  EXPECT_EQ(r.metadata().start_steady_ns, m.start_steady_ns);
  EXPECT_EQ(r.metadata().version_major, kRecordingVersionMajor);
  EXPECT_EQ(read_chunks(r), chunks);
  const RecordingReadStats& s = r.stats();
  EXPECT_TRUE(s.clean()) << s.describe();
  EXPECT_EQ(s.chunks, chunks.size());
  EXPECT_EQ(s.recorded_chunks, chunks.size());
  EXPECT_EQ(s.events, 1u);
  ASSERT_EQ(r.events().size(), 1u);
  EXPECT_EQ(r.events()[0].text, "reconnected");
  EXPECT_EQ(s.file_bytes, file.size());
}

TEST(Recording, FileRoundTripWithChunksLargerThanTheBufferAndTheRecordLimit) {
  const fs::path path = scratch("big.mtrec");
  std::vector<Chunk> chunks = sample_chunks(50, 2);
  chunks[10].bytes.assign(100'000, 0xA5);               // larger than the 4 KiB buffer: written directly
  chunks[20].bytes.assign(kRecordingMaxChunkBytes + 7, 0x11);  // split into two records
  RecordingWriterOptions opt;
  opt.buffer_bytes = 4096;
  {
    RecordingWriter w(path, {}, opt);
    for (const Chunk& c : chunks) ASSERT_TRUE(w.add(c.bytes, c.time));
    ASSERT_TRUE(w.close());
    EXPECT_EQ(w.counters().chunks, chunks.size() + 1);
    EXPECT_EQ(w.counters().lost_chunks, 0u);
  }
  RecordingReader r(path);
  std::vector<Chunk> got = read_chunks(r);
  ASSERT_EQ(got.size(), chunks.size() + 1);
  EXPECT_EQ(got[20].bytes.size(), kRecordingMaxChunkBytes);
  EXPECT_EQ(got[21].bytes.size(), 7u);
  EXPECT_EQ(got[21].time, chunks[20].time);
  got[20].bytes.insert(got[20].bytes.end(), got[21].bytes.begin(), got[21].bytes.end());
  got.erase(got.begin() + 21);
  EXPECT_EQ(got, chunks);
  EXPECT_TRUE(r.stats().clean()) << r.stats().describe();
  fs::remove_all(path.parent_path());
}

TEST(Recording, HandBuiltFileFromTheDocumentedLayoutIsRead) {
  Bytes fields;
  const std::string id = "dev-1";
  put_le(fields, 1, 2);
  put_le(fields, id.size(), 4);
  fields.insert(fields.end(), id.begin(), id.end());
  put_le(fields, 999, 2);  // a field of a newer minor version: skipped
  put_le(fields, 3, 4);
  fields.insert(fields.end(), {1, 2, 3});
  Bytes f = hand_header(1, 7, fields);
  hand_record(f, 'C', {1, 2, 3, 0xFF}, 42);
  hand_record(f, 'Q', {9, 9}, 43);  // a record type of a newer minor version: skipped
  hand_record(f, 'C', {4, 0xFF}, 44);
  Bytes end;
  put_le(end, 2, 8);
  put_le(end, 6, 8);
  hand_record(f, 'Z', end, 45);
  RecordingReader r{std::span<const std::uint8_t>(f)};
  EXPECT_EQ(r.metadata().device_id, id);
  EXPECT_EQ(r.metadata().version_minor, 7);
  EXPECT_EQ(r.metadata().unknown_fields, 1u);
  const std::vector<Chunk> got = read_chunks(r);
  EXPECT_EQ(got, (std::vector<Chunk>{{{1, 2, 3, 0xFF}, 42}, {{4, 0xFF}, 44}}));
  EXPECT_EQ(r.stats().unknown_records, 1u);
  EXPECT_TRUE(r.stats().clean()) << r.stats().describe();
  EXPECT_EQ(r.stats().recorded_bytes, 6u);
}

// The reader's CRC-32C (the crc32 instruction where the CPU has it, else the tables) against the bitwise
// reference: records of every payload length 0..64 built by hand are all read, and one flipped bit in
// any of them makes exactly that record damaged.
TEST(Recording, RecordChecksAgreeWithTheBitwiseCrcAtEveryLength) {
  std::mt19937 rng(5);
  std::vector<Bytes> payloads;
  for (std::size_t n = 0; n <= 64; ++n) {
    Bytes b(n);
    for (auto& x : b) x = static_cast<std::uint8_t>(rng());
    payloads.push_back(b);
  }
  auto file_of = [&](std::size_t flip_record, std::size_t flip_bit) {
    Bytes f = hand_header(1, 0, {});
    for (std::size_t i = 0; i < payloads.size(); ++i) {
      Bytes p = payloads[i];
      if (i == flip_record) p[flip_bit / 8] ^= static_cast<std::uint8_t>(1u << (flip_bit % 8));
      hand_record(f, 'C', payloads[i], 100 + i);
      if (i == flip_record) std::copy(p.begin(), p.end(), f.end() - 4 - static_cast<std::ptrdiff_t>(p.size()));
    }
    return f;
  };
  std::vector<Chunk> want;
  for (std::size_t i = 1; i < payloads.size(); ++i) want.push_back({payloads[i], 100 + i});  // an empty chunk is no chunk
  {
    const Bytes f = file_of(payloads.size(), 0);
    RecordingReader r{std::span<const std::uint8_t>(f)};
    EXPECT_EQ(read_chunks(r), want);
    EXPECT_EQ(r.stats().damaged_regions, 0u) << r.stats().describe();
  }
  for (std::size_t i = 1; i < payloads.size(); ++i) {
    const std::size_t bit = static_cast<std::size_t>(rng()) % (8 * payloads[i].size());
    const Bytes f = file_of(i, bit);
    RecordingReader r{std::span<const std::uint8_t>(f)};
    std::vector<Chunk> damaged = want;
    damaged.erase(damaged.begin() + static_cast<std::ptrdiff_t>(i - 1));
    EXPECT_EQ(read_chunks(r), damaged) << "length " << i << ", bit " << bit;
    EXPECT_EQ(r.stats().damaged_regions, 1u) << "length " << i << ", bit " << bit;
  }
}

// Version 1.1's starts_at_frame: written only when true, read back; a 1.0 file (no such field) reads as
// unknown (false), so its first partial frame is still discarded by the decoder; a malformed field is
// a header error.
TEST(Recording, StartsAtFrameRoundTripsAndOlderFilesReadAsUnknown) {
  RecordingMetadata m = sample_metadata();
  for (const bool aligned : {false, true}) {
    m.starts_at_frame = aligned;
    const Bytes file = write_memory(sample_chunks(3, 2), m);
    RecordingReader r{std::span<const std::uint8_t>(file)};
    EXPECT_EQ(r.metadata().starts_at_frame, aligned);
    EXPECT_EQ(r.metadata().version_minor, 1);
    EXPECT_EQ(r.metadata().unknown_fields, 0u);
  }
  auto hand_file = [](std::initializer_list<std::uint8_t> value, std::uint16_t minor) {
    Bytes fields;
    put_le(fields, 9, 2);
    put_le(fields, value.size(), 4);
    fields.insert(fields.end(), value);
    Bytes f = hand_header(1, minor, fields);
    hand_record(f, 'C', {1, 2, 0xFF}, 42);
    return f;
  };
  const Bytes old_file = hand_header(1, 0, {});  // a 1.0 header has no field 9
  EXPECT_FALSE(RecordingReader{std::span<const std::uint8_t>(old_file)}.metadata().starts_at_frame);
  const Bytes yes = hand_file({1}, 1);
  EXPECT_TRUE(RecordingReader{std::span<const std::uint8_t>(yes)}.metadata().starts_at_frame);
  const Bytes no = hand_file({0}, 1);
  EXPECT_FALSE(RecordingReader{std::span<const std::uint8_t>(no)}.metadata().starts_at_frame);
  for (const Bytes& bad : {hand_file({2}, 1), hand_file({1, 0}, 1), hand_file({}, 1)}) {
    try {
      RecordingReader r{std::span<const std::uint8_t>(bad)};
      ADD_FAILURE() << "a malformed field 9 was accepted";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("field 9 is not one byte 0 or 1"), std::string::npos) << e.what();
    }
  }
}

TEST(Recording, TruncatedAtEveryByteDeliversEveryCompleteRecordAndReportsTheCut) {
  const std::vector<Chunk> chunks = sample_chunks(12, 3);
  const Bytes file = write_memory(chunks, sample_metadata(), /*with_event=*/false);
  std::size_t header = 0;
  const std::vector<std::size_t> ends = record_ends(file, &header);
  ASSERT_EQ(ends.size(), chunks.size() + 1);  // the chunks and the end record
  const fs::path path = scratch("cut.mtrec");
  for (std::size_t len = 0; len < file.size(); ++len) {
    const std::span<const std::uint8_t> prefix(file.data(), len);
    if (len < header) {
      EXPECT_THROW(RecordingReader{prefix}, Error) << "length " << len;
      continue;
    }
    RecordingReader r{prefix};
    const std::vector<Chunk> got = read_chunks(r);
    const auto complete = static_cast<std::size_t>(std::upper_bound(ends.begin(), ends.end(), len) - ends.begin());
    const bool at_boundary = len == header || std::binary_search(ends.begin(), ends.end(), len);
    ASSERT_EQ(got.size(), std::min(complete, chunks.size())) << "length " << len;
    EXPECT_TRUE(std::equal(got.begin(), got.end(), chunks.begin())) << "length " << len;
    const RecordingReadStats& s = r.stats();
    EXPECT_EQ(s.truncated_tail, !at_boundary) << "length " << len;
    EXPECT_EQ(s.damaged_regions, 0u) << "length " << len;
    EXPECT_FALSE(s.end_record) << "length " << len;
    EXPECT_FALSE(s.clean());
    EXPECT_EQ(s.tail_bytes, at_boundary ? 0 : len - (complete == 0 ? header : ends[complete - 1]));
    RecordingChunk c;
    EXPECT_FALSE(r.next(c));  // stays at the end
    // The file reader (buffered window) agrees with the memory reader.
    {
      std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(file.data()),
                                                  static_cast<std::streamsize>(len));
    }
    RecordingReader fr(path);
    EXPECT_EQ(read_chunks(fr), got) << "length " << len;
    EXPECT_EQ(fr.stats().tail_bytes, s.tail_bytes);
    EXPECT_EQ(fr.stats().file_bytes, len);
  }
  fs::remove_all(path.parent_path());
}

TEST(Recording, HeaderDamageIsAClearError) {
  const Bytes file = write_memory(sample_chunks(3, 4), sample_metadata());
  std::size_t header = 0;
  record_ends(file, &header);
  for (std::size_t i = 0; i < header; ++i) {
    Bytes bad = file;
    bad[i] ^= 0x20;
    try {
      RecordingReader r{std::span<const std::uint8_t>(bad)};
      ADD_FAILURE() << "byte " << i << " flipped: no error";
    } catch (const Error& e) {
      const std::string what = e.what();
      EXPECT_TRUE(what.find("damaged") != std::string::npos || what.find("not a magtrack recording") != std::string::npos ||
                  what.find("cut off") != std::string::npos)
          << "byte " << i << ": " << what;
    }
  }
  EXPECT_THROW(RecordingReader{std::span<const std::uint8_t>()}, Error);
  const Bytes frames{1, 2, 3, 0xFF, 4, 5, 6, 0xFF};
  try {
    RecordingReader r{std::span<const std::uint8_t>(frames)};
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("file:PATH"), std::string::npos) << e.what();
  }
  try {
    RecordingReader r(scratch("missing") / "nothing.mtrec");
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("cannot open"), std::string::npos) << e.what();
  }
}

TEST(Recording, NewerMajorVersionSaysToUpgrade) {
  const Bytes f = hand_header(2, 0, {});
  try {
    RecordingReader r{std::span<const std::uint8_t>(f)};
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("newer magtrack"), std::string::npos) << e.what();
  }
}

// The writer stamps its end record with the clock at close(): the same file with that record's time set
// (checks recomputed), so that a test reads the same bytes on every run.
Bytes with_end_time(const Bytes& file, const std::vector<std::size_t>& ends, std::size_t header, std::uint64_t time) {
  const std::size_t start = ends.size() >= 2 ? ends[ends.size() - 2] : header;
  EXPECT_EQ(file.at(start + 3), 'Z') << "the last record is not the end record";
  Bytes out(file.begin(), file.begin() + static_cast<std::ptrdiff_t>(start));
  hand_record(out, 'Z', Bytes(file.begin() + static_cast<std::ptrdiff_t>(start + 20), file.end() - 4), time);
  return out;
}

// One damaged byte anywhere after the header costs at most the record it is in; everything delivered
// is an original chunk, in order.
// The end record's time is fixed: damage in the last record lets the reader scan to the end of the file,
// and where fewer bytes than a record head are left and they start like one ("M", "MT", "MTR") it cannot
// tell them from a record cut off there (a truncated tail). With the clock's end time about one run in
// 256 ended so (a last byte 'M'), and the test failed then.
TEST(Recording, DamageAnywhereLosesOnlyTheRecordItHits) {
  const std::vector<Chunk> chunks = sample_chunks(10, 5);
  std::size_t header = 0;
  const Bytes written = write_memory(chunks, {}, /*with_event=*/false);
  const Bytes file = with_end_time(written, record_ends(written, &header), header, 2'000'000'000);
  const std::vector<std::size_t> ends = record_ends(file, &header);
  ASSERT_EQ(file.size(), written.size());
  for (std::size_t left = 1; left < 20; ++left) {  // 20: a record head and its check
    ASSERT_NE(std::memcmp(file.data() + file.size() - left, "MTR", std::min<std::size_t>(left, 3)), 0)
        << "the file's last " << left << " bytes start like a cut-off record head";
  }
  for (std::size_t i = header; i < file.size(); ++i) {
    for (std::uint8_t flip : {std::uint8_t{0x01}, std::uint8_t{0x80}, std::uint8_t{0xFF}}) {
      Bytes bad = file;
      bad[i] ^= flip;
      RecordingReader r{std::span<const std::uint8_t>(bad)};
      const std::vector<Chunk> got = read_chunks(r);
      const auto hit = static_cast<std::size_t>(std::upper_bound(ends.begin(), ends.end(), i) - ends.begin());
      std::vector<Chunk> expected = chunks;
      if (hit < chunks.size()) expected.erase(expected.begin() + static_cast<std::ptrdiff_t>(hit));
      ASSERT_EQ(got, expected) << "byte " << i << " ^ " << int{flip};
      EXPECT_EQ(r.stats().damaged_regions, 1u) << "byte " << i;
      EXPECT_FALSE(r.stats().clean());
      EXPECT_FALSE(r.stats().truncated_tail) << "byte " << i;
      EXPECT_EQ(r.stats().end_record, hit < chunks.size()) << "byte " << i;
    }
  }
}

TEST(Recording, GarbageInsertedBetweenRecordsIsSkippedAndCounted) {
  const std::vector<Chunk> chunks = sample_chunks(6, 6);
  const Bytes file = write_memory(chunks, {}, false);
  std::size_t header = 0;
  const std::vector<std::size_t> ends = record_ends(file, &header);
  Bytes bad(file.begin(), file.begin() + static_cast<std::ptrdiff_t>(ends[2]));
  const Bytes garbage{'M', 'T', 'R', 'C', 0, 0, 0, 0, 'M', 'x', 0xFF, 7};
  bad.insert(bad.end(), garbage.begin(), garbage.end());
  bad.insert(bad.end(), file.begin() + static_cast<std::ptrdiff_t>(ends[2]), file.end());
  RecordingReader r{std::span<const std::uint8_t>(bad)};
  EXPECT_EQ(read_chunks(r), chunks);
  EXPECT_EQ(r.stats().damaged_regions, 1u);
  EXPECT_EQ(r.stats().damaged_bytes, garbage.size());
  EXPECT_EQ(r.stats().first_damage_offset, ends[2]);
  EXPECT_TRUE(r.stats().end_record);
  EXPECT_NE(r.stats().describe().find("DAMAGED"), std::string::npos);
}

// A disk that fills up: the writer stops at the first refused write, the file holds a readable prefix,
// and what is lost is at most the buffer that did not fit.
TEST(Recording, FullDiskLosesAtMostTheLastBuffer) {
  const std::vector<Chunk> chunks = sample_chunks(3000, 7);
  RecordingWriterOptions opt;
  opt.buffer_bytes = 4096;
  opt.flush_interval = std::chrono::hours(1);
  for (std::size_t capacity : {std::size_t{5000}, std::size_t{20'000}, std::size_t{77'777}}) {
    Bytes disk;
    std::size_t added = 0;
    RecordingWriterCounters counters;
    {
      RecordingWriter w(std::make_unique<MemorySink>(&disk, capacity), sample_metadata(), opt);
      for (const Chunk& c : chunks) {
        ++added;
        if (!w.add(c.bytes, c.time)) break;
      }
      EXPECT_TRUE(w.failed());
      EXPECT_NE(w.error().find("No space left"), std::string::npos) << w.error();
      EXPECT_FALSE(w.add(chunks[0].bytes, 1));  // stays failed
      EXPECT_FALSE(w.close());
      counters = w.counters();
    }
    ASSERT_LT(added, chunks.size());
    EXPECT_EQ(disk.size(), capacity);
    RecordingReader r{std::span<const std::uint8_t>(disk)};
    const std::vector<Chunk> got = read_chunks(r);
    ASSERT_FALSE(got.empty());
    EXPECT_TRUE(std::equal(got.begin(), got.end(), chunks.begin()));  // a prefix, unchanged
    EXPECT_EQ(got.size() + counters.lost_chunks, counters.chunks);
    std::size_t lost_bytes = 0;
    for (std::size_t i = got.size(); i < added; ++i) lost_bytes += 24 + chunks[i].bytes.size();
    EXPECT_LE(lost_bytes, opt.buffer_bytes + 24 + 80) << "capacity " << capacity;  // one buffer (+ the record that overflowed it)
    EXPECT_EQ(r.stats().damaged_regions, 0u);
    EXPECT_FALSE(r.stats().end_record);
  }
}

TEST(Recording, DevFullIsAClearErrorAtTheHeader) {
  if (!fs::exists("/dev/full")) GTEST_SKIP() << "no /dev/full";
  try {
    RecordingWriter w(fs::path("/dev/full"), sample_metadata());
    ADD_FAILURE() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("No space left on device"), std::string::npos) << e.what();
  }
}

TEST(Recording, FlushIntervalBoundsWhatACrashLoses) {
  const fs::path path = scratch("interval.mtrec");
  RecordingWriterOptions opt;
  opt.flush_interval = std::chrono::milliseconds(1);
  RecordingWriter w(path, {}, opt);
  const Bytes a{1, 2, 3};
  ASSERT_TRUE(w.add(a, 10));
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ASSERT_TRUE(w.poll());
  {
    RecordingReader r(path);  // while the writer is still open, as after a crash
    EXPECT_EQ(read_chunks(r), (std::vector<Chunk>{{a, 10}}));
    EXPECT_FALSE(r.stats().end_record);
    EXPECT_NE(r.stats().describe().find("no end record"), std::string::npos);
  }
  ASSERT_TRUE(w.close());
  RecordingReader r(path);
  EXPECT_EQ(read_chunks(r).size(), 1u);
  EXPECT_TRUE(r.stats().clean());
  fs::remove_all(path.parent_path());
}

TEST(Recording, InvalidOptionsAreRejected) {
  RecordingWriterOptions opt;
  opt.buffer_bytes = 10;
  std::string why;
  EXPECT_FALSE(opt.IsValid(&why));
  EXPECT_FALSE(why.empty());
  Bytes disk;
  EXPECT_THROW(RecordingWriter(std::make_unique<MemorySink>(&disk, SIZE_MAX), {}, opt), Error);
}

TEST(RecordingReplay, HandsOutTheChunksWithTheirRecordedTimes) {
  const std::vector<Chunk> chunks = sample_chunks(40, 8);
  const Bytes file = write_memory(chunks, sample_metadata());
  RecordingReplay replay(std::make_unique<RecordingReader>(std::span<const std::uint8_t>(file)), "rec:memory");
  EXPECT_FALSE(replay.writable());
  EXPECT_THROW(replay.write(Bytes{1}), Error);
  EXPECT_EQ(replay.metadata().device_id, sample_metadata().device_id);
  std::vector<Chunk> got;
  std::array<std::uint8_t, 4096> buf{};
  for (;;) {
    const ReadResult r = replay.read(buf, std::chrono::microseconds(0));
    if (r.status == ReadStatus::kEnd) break;
    ASSERT_EQ(r.status, ReadStatus::kData);
    got.push_back({Bytes(buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(r.bytes)), r.receive_time_ns});
  }
  EXPECT_EQ(got, chunks);  // chunking and times as recorded
  EXPECT_EQ(replay.read(buf, std::chrono::microseconds(0)).status, ReadStatus::kEnd);
  EXPECT_EQ(replay.counters().bytes_dropped, 0u);

  // A small read buffer gets each chunk in pieces, all with the chunk's time.
  RecordingReplay small(std::make_unique<RecordingReader>(std::span<const std::uint8_t>(file)), "rec:memory");
  Bytes joined, expected;
  std::array<std::uint8_t, 7> piece{};
  std::size_t index = 0, used = 0;
  for (;;) {
    const ReadResult r = small.read(piece, std::chrono::microseconds(0));
    if (r.status == ReadStatus::kEnd) break;
    ASSERT_EQ(r.receive_time_ns, chunks[index].time);
    used += r.bytes;
    if (used == chunks[index].bytes.size()) ++index, used = 0;
    joined.insert(joined.end(), piece.begin(), piece.begin() + static_cast<std::ptrdiff_t>(r.bytes));
  }
  for (const Chunk& c : chunks) expected.insert(expected.end(), c.bytes.begin(), c.bytes.end());
  EXPECT_EQ(joined, expected);
}

TEST(RecordingReplay, RealtimePacingFollowsTheRecordedTimes) {
  std::vector<Chunk> chunks(11);
  for (std::size_t i = 0; i < chunks.size(); ++i) chunks[i] = {{static_cast<std::uint8_t>(i), 0xFF}, 5'000'000 + i * 3'000'000};
  const Bytes file = write_memory(chunks, {}, false);
  ReplayOptions opt;
  opt.realtime = true;
  RecordingReplay replay(std::make_unique<RecordingReader>(std::span<const std::uint8_t>(file)), "rec:memory", opt);
  std::array<std::uint8_t, 64> buf{};
  const auto t0 = std::chrono::steady_clock::now();
  std::size_t timeouts = 0, data = 0;
  for (;;) {
    const ReadResult r = replay.read(buf, std::chrono::microseconds(1000));
    if (r.status == ReadStatus::kEnd) break;
    if (r.status == ReadStatus::kTimeout) ++timeouts;
    if (r.status == ReadStatus::kData) ++data;
  }
  const auto elapsed = std::chrono::steady_clock::now() - t0;
  EXPECT_EQ(data, chunks.size());
  EXPECT_GE(elapsed, std::chrono::milliseconds(30));  // the recorded span; never earlier
  EXPECT_GT(timeouts, 0u);                            // a 1 ms timeout is honoured while waiting
  ReplayOptions bad;
  bad.speed = 0.0;
  EXPECT_FALSE(bad.IsValid());
}

}  // namespace
