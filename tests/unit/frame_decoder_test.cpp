// FrameDecoder: incremental decoding, synchronisation, K inference and lock, counters, gap reporting,
// and what CRC-8 plus the word range checks guarantee against corruption.
#include <magtrack/error.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/raw_frame.hpp>
#include <magtrack/wire.hpp>

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstdlib>
#include <new>
#include <ostream>
#include <random>
#include <stdexcept>
#include <vector>

#include "allocation_counter.hpp"

namespace {

using namespace magtrack;
using Bytes = std::vector<std::uint8_t>;

// A sent frame: what the decoder must deliver (sequence and receive time are checked separately).
struct Sent {
  unsigned seq = 0;
  std::vector<std::int16_t> xyz;
  Bytes bytes;
};

Sent make_frame(std::mt19937& rng, std::size_t k, unsigned seq) {
  std::uniform_int_distribution<int> d(wire::kReadingMin, wire::kReadingMax);
  Sent s;
  s.seq = seq % wire::kSeqModulo;
  s.xyz.resize(3 * k);
  for (auto& v : s.xyz) v = static_cast<std::int16_t>(d(rng));
  // Range ends now and then.
  if (rng() % 4 == 0) s.xyz[rng() % s.xyz.size()] = static_cast<std::int16_t>(rng() % 2 ? wire::kReadingMin : wire::kReadingMax);
  s.bytes.resize(wire::frame_size(k));
  const std::size_t n = wire::encode_frame(seq, s.xyz.data(), k, s.bytes.data(), s.bytes.size());
  EXPECT_EQ(n, s.bytes.size());
  return s;
}

bool same_payload(const RawFrame& f, const Sent& s) {
  return f.wire_seq == s.seq && f.num_sensors * 3u == s.xyz.size() && std::equal(s.xyz.begin(), s.xyz.end(), f.raw().begin());
}

struct Event {
  enum Kind { kFrame, kGap, kReject } kind = kFrame;
  RawFrame frame{};
  SequenceGap gap{};
  Rejection rejection{};
};

bool operator==(const Event& a, const Event& b) {
  if (a.kind != b.kind) return false;
  switch (a.kind) {
    case Event::kFrame: return a.frame == b.frame;
    case Event::kGap:
      return a.gap.wire_seq_before == b.gap.wire_seq_before && a.gap.wire_seq_after == b.gap.wire_seq_after &&
             a.gap.sequence_before == b.gap.sequence_before && a.gap.sequence_after == b.gap.sequence_after &&
             a.gap.missing == b.gap.missing && a.gap.accepted_before == b.gap.accepted_before &&
             a.gap.stream_offset == b.gap.stream_offset;
    case Event::kReject:
      return a.rejection.reason == b.rejection.reason && a.rejection.overlong == b.rejection.overlong &&
             a.rejection.bytes == b.rejection.bytes && a.rejection.accepted_before == b.rejection.accepted_before &&
             a.rejection.stream_offset == b.rejection.stream_offset;
  }
  return false;
}

struct Recorder final : FrameSink {
  std::vector<Event> events;
  std::vector<RawFrame> frames;
  std::vector<SequenceGap> gaps;
  std::vector<Rejection> rejections;
  void on_frame(const RawFrame& f) override {
    frames.push_back(f);
    Event e;
    e.kind = Event::kFrame;
    e.frame = f;
    events.push_back(e);
  }
  void on_gap(const SequenceGap& g) override {
    gaps.push_back(g);
    Event e;
    e.kind = Event::kGap;
    e.gap = g;
    events.push_back(e);
  }
  void on_reject(const Rejection& r) override {
    rejections.push_back(r);
    Event e;
    e.kind = Event::kReject;
    e.rejection = r;
    events.push_back(e);
  }
};

void expect_invariant(const FrameDecoder& d) {
  const auto& c = d.counters();
  EXPECT_EQ(c.bytes_fed, c.bytes_accepted + c.bytes_discarded + d.pending_bytes());
  EXPECT_LE(d.pending_bytes(), wire::frame_size(wire::kMaxSensors) - 1);
}

struct Decoded {
  Recorder rec;
  DecoderCounters counters;
};

Decoded decode(const Bytes& stream, DecoderOptions opt, std::uint64_t t = 0) {
  FrameDecoder d(opt);
  Decoded out;
  d.feed(stream, out.rec, t);
  expect_invariant(d);
  out.counters = d.counters();
  return out;
}

// Feeds `stream` in random chunks (sizes 0..max_chunk).
Decoded decode_chunked(const Bytes& stream, DecoderOptions opt, std::mt19937& rng, std::size_t max_chunk) {
  FrameDecoder d(opt);
  Decoded out;
  std::size_t pos = 0;
  while (pos < stream.size()) {
    const std::size_t n = std::min(stream.size() - pos, static_cast<std::size_t>(rng() % (max_chunk + 1)));
    d.feed(std::span<const std::uint8_t>(stream.data() + pos, n), out.rec);
    pos += n;
    expect_invariant(d);
  }
  out.counters = d.counters();
  return out;
}

void append(Bytes& to, const Bytes& b) { to.insert(to.end(), b.begin(), b.end()); }

// A stream: a partial frame (discarded at sync), then frames with consecutive seq starting at `first_seq`.
struct Stream {
  Bytes bytes;
  std::vector<Sent> sent;
};

Stream clean_stream(std::mt19937& rng, std::size_t k, std::size_t frames, unsigned first_seq = 0,
                    bool leading_partial = true) {
  Stream s;
  if (leading_partial) {
    const Sent partial = make_frame(rng, k, first_seq + wire::kSeqModulo - 1);
    s.bytes.insert(s.bytes.end(), partial.bytes.begin() + 7, partial.bytes.end());
  }
  for (std::size_t i = 0; i < frames; ++i) {
    s.sent.push_back(make_frame(rng, k, first_seq + static_cast<unsigned>(i)));
    append(s.bytes, s.sent.back().bytes);
  }
  return s;
}

// ---------------------------------------------------------------------------------------------------------

TEST(FrameDecoder, DecodesCleanStreamAfterSync) {
  std::mt19937 rng(10);
  const Stream s = clean_stream(rng, 8, 100, 5);
  const auto d = decode(s.bytes, {}, 1234);
  ASSERT_EQ(d.rec.frames.size(), 100u);
  for (std::size_t i = 0; i < 100; ++i) {
    const RawFrame& f = d.rec.frames[i];
    EXPECT_TRUE(same_payload(f, s.sent[i])) << i;
    EXPECT_EQ(f.sequence, 5u + i);
    EXPECT_EQ(f.num_sensors, 8u);
    EXPECT_EQ(f.sensor_map, 0xFFu);
    EXPECT_EQ(f.receive_time_ns, 1234u);
  }
  const auto& c = d.counters;
  EXPECT_EQ(c.frames_accepted, 100u);
  EXPECT_EQ(c.frames_rejected(), 0u);
  EXPECT_EQ(c.gaps, 0u);
  EXPECT_EQ(c.frames_missing, 0u);
  EXPECT_EQ(c.bytes_discarded_at_sync, wire::frame_size(8) - 7);
  EXPECT_EQ(c.bytes_discarded, c.bytes_discarded_at_sync);
  EXPECT_EQ(c.bytes_accepted, 100 * wire::frame_size(8));
  EXPECT_TRUE(d.rec.rejections.empty());
}

TEST(FrameDecoder, BytesBeforeFirstTerminatorAreSyncDiscardNotRejection) {
  std::mt19937 rng(11);
  // The stream starts exactly at a frame: by default that first frame is an unaligned partial one.
  const Stream s = clean_stream(rng, 4, 3, 0, false);
  const auto d = decode(s.bytes, {});
  ASSERT_EQ(d.rec.frames.size(), 2u);
  EXPECT_EQ(d.rec.frames[0].wire_seq, 1u);
  EXPECT_EQ(d.counters.bytes_discarded_at_sync, wire::frame_size(4));
  EXPECT_EQ(d.counters.frames_rejected(), 0u);
  EXPECT_EQ(d.counters.gaps, 0u);  // no gap: nothing was accepted before

  // aligned_start: the stream is known to start at a frame boundary.
  DecoderOptions opt;
  opt.aligned_start = true;
  const auto a = decode(s.bytes, opt);
  ASSERT_EQ(a.rec.frames.size(), 3u);
  EXPECT_EQ(a.counters.bytes_discarded, 0u);

  // Nothing but garbage without 0xFF: all of it is pending sync discard, counted, no event.
  FrameDecoder dec;
  Recorder rec;
  const Bytes garbage(1000, 0x41);
  dec.feed(garbage, rec);
  EXPECT_FALSE(dec.synchronized());
  EXPECT_EQ(dec.counters().bytes_discarded_at_sync, 1000u);
  EXPECT_TRUE(rec.events.empty());
  expect_invariant(dec);
}

TEST(FrameDecoder, RandomChunkingsEqualOneShot) {
  std::mt19937 rng(12);
  // A messy stream: frames of K = 6 with gaps, garbage, truncations, bit flips, a K = 2 frame, empty runs
  // and an overlong run.
  Stream s = clean_stream(rng, 6, 0);
  unsigned seq = 100;
  for (int i = 0; i < 400; ++i) {
    Sent f = make_frame(rng, 6, seq);
    seq += 1 + (rng() % 10 == 0 ? static_cast<unsigned>(rng() % 50) : 0u);
    switch (rng() % 12) {
      case 0: f.bytes[rng() % f.bytes.size()] ^= static_cast<std::uint8_t>(1u << (rng() % 8)); break;
      case 1: f.bytes.resize(rng() % f.bytes.size()); break;
      case 2: f.bytes.insert(f.bytes.begin() + static_cast<long>(rng() % f.bytes.size()), 0xFF); break;
      case 3:
        for (int g = static_cast<int>(rng() % 40); g > 0; --g) s.bytes.push_back(static_cast<std::uint8_t>(rng()));
        break;
      case 4: f = make_frame(rng, 2, seq); break;
      case 5: s.bytes.push_back(0xFF); break;
      case 6:
        if (rng() % 8 == 0) s.bytes.insert(s.bytes.end(), 700 + rng() % 500, 0x12);
        break;
      default: break;
    }
    append(s.bytes, f.bytes);
  }
  for (bool aligned : {false, true}) {
    for (std::size_t k : {std::size_t{0}, std::size_t{6}}) {
      DecoderOptions opt;
      opt.num_sensors = k;
      opt.aligned_start = aligned;
      const auto one = decode(s.bytes, opt);
      ASSERT_GT(one.counters.frames_accepted, 200u);
      ASSERT_GT(one.counters.frames_rejected(), 50u);
      ASSERT_GT(one.counters.gaps, 10u);
      ASSERT_GT(one.counters.overlong_runs, 0u);
      for (std::size_t max_chunk : {1u, 2u, 7u, 53u, 300u, 5000u}) {
        const auto chunked = decode_chunked(s.bytes, opt, rng, max_chunk);
        EXPECT_EQ(chunked.counters, one.counters) << max_chunk;
        ASSERT_EQ(chunked.rec.events.size(), one.rec.events.size()) << max_chunk;
        EXPECT_TRUE(chunked.rec.events == one.rec.events) << max_chunk;
      }
      // One byte per feed() exactly.
      FrameDecoder d(opt);
      Recorder rec;
      for (std::uint8_t b : s.bytes) d.feed(std::span<const std::uint8_t>(&b, 1), rec);
      EXPECT_EQ(d.counters(), one.counters);
      EXPECT_TRUE(rec.events == one.rec.events);
    }
  }
}

TEST(FrameDecoder, InfersKThenLocksIt) {
  std::mt19937 rng(13);
  Bytes stream{0xFF};
  const Sent a = make_frame(rng, 3, 0), b = make_frame(rng, 5, 1), c = make_frame(rng, 3, 2);
  append(stream, a.bytes);
  append(stream, b.bytes);
  append(stream, c.bytes);
  const auto d = decode(stream, {});
  ASSERT_EQ(d.rec.frames.size(), 2u);
  EXPECT_TRUE(same_payload(d.rec.frames[0], a));
  EXPECT_TRUE(same_payload(d.rec.frames[1], c));
  EXPECT_EQ(d.counters.rejected_wrong_length, 1u);
  ASSERT_EQ(d.rec.rejections.size(), 1u);
  // Rejected as soon as it outgrew a K = 3 frame.
  EXPECT_TRUE(d.rec.rejections[0].overlong);
  EXPECT_EQ(d.rec.rejections[0].bytes, wire::frame_size(3));
  EXPECT_EQ(d.rec.rejections[0].accepted_before, 1u);
  EXPECT_EQ(d.rec.rejections[0].stream_offset, 1 + wire::frame_size(3));
  ASSERT_EQ(d.rec.gaps.size(), 1u);  // seq 1 (the rejected frame) is missing
  EXPECT_EQ(d.rec.gaps[0].missing, 1u);

  FrameDecoder dec;
  Recorder rec;
  EXPECT_EQ(dec.num_sensors(), 0u);
  dec.feed(stream, rec);
  EXPECT_EQ(dec.num_sensors(), 3u);
  EXPECT_EQ(dec.sensor_map(), 0b111u);
}

TEST(FrameDecoder, GivenKRejectsOtherLengthsFromTheStart) {
  std::mt19937 rng(14);
  Bytes stream{0xFF};
  const Sent a = make_frame(rng, 3, 0), b = make_frame(rng, 5, 1), c = make_frame(rng, 64, 2);
  append(stream, a.bytes);
  append(stream, b.bytes);
  append(stream, c.bytes);
  DecoderOptions opt;
  opt.num_sensors = 5;
  const auto d = decode(stream, opt);
  ASSERT_EQ(d.rec.frames.size(), 1u);
  EXPECT_TRUE(same_payload(d.rec.frames[0], b));
  EXPECT_EQ(d.counters.rejected_wrong_length, 2u);
  EXPECT_EQ(d.counters.overlong_runs, 1u);  // the K = 64 frame outgrows a K = 5 frame
  // K = 64 is the largest K and decodes with inference.
  const auto e = decode(stream, {});
  EXPECT_EQ(e.rec.frames.size(), 1u);
  opt.num_sensors = 64;
  const auto f = decode(stream, opt);
  ASSERT_EQ(f.rec.frames.size(), 1u);
  EXPECT_TRUE(same_payload(f.rec.frames[0], c));
  EXPECT_EQ(f.rec.frames[0].sensor_map, ~SensorMap{0});
}

TEST(FrameDecoder, SensorMapOption) {
  std::mt19937 rng(15);
  Bytes stream{0xFF};
  append(stream, make_frame(rng, 3, 0).bytes);
  DecoderOptions opt;
  opt.sensor_map = 0b1010010;  // slots 1, 4, 6
  const auto d = decode(stream, opt);
  ASSERT_EQ(d.rec.frames.size(), 1u);
  EXPECT_EQ(d.rec.frames[0].sensor_map, 0b1010010u);
  EXPECT_EQ(sensor_slot(d.rec.frames[0].sensor_map, 0), 1u);
  EXPECT_EQ(sensor_slot(d.rec.frames[0].sensor_map, 2), 6u);
  EXPECT_EQ(sensor_slot(d.rec.frames[0].sensor_map, 3), RawFrame::kMaxSensors);
  EXPECT_EQ(FrameDecoder(opt).num_sensors(), 3u);  // the map implies K
  opt.num_sensors = 4;
  EXPECT_THROW(FrameDecoder{opt}, Error);
  DecoderOptions too_many;
  too_many.num_sensors = wire::kMaxSensors + 1;
  EXPECT_THROW(FrameDecoder{too_many}, Error);
  EXPECT_EQ(default_sensor_map(0), 0u);
  EXPECT_EQ(default_sensor_map(8), 0xFFu);
  EXPECT_EQ(default_sensor_map(64), ~SensorMap{0});
}

TEST(FrameDecoder, SequenceWrapIsNoGapAndUnwraps) {
  std::mt19937 rng(16);
  const Stream s = clean_stream(rng, 2, 5, 16381);  // 16381 16382 16383 0 1
  const auto d = decode(s.bytes, {});
  ASSERT_EQ(d.rec.frames.size(), 5u);
  EXPECT_EQ(d.counters.gaps, 0u);
  const std::uint16_t wire_seqs[] = {16381, 16382, 16383, 0, 1};
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_EQ(d.rec.frames[i].wire_seq, wire_seqs[i]);
    EXPECT_EQ(d.rec.frames[i].sequence, 16381u + i);
  }
}

TEST(FrameDecoder, GapsAreReportedWithPosition) {
  std::mt19937 rng(17);
  // seq: 16380, 16381, [16382..16383, 0..2 missing: 5], 3, 4, [5 missing: 1], 6, then 6 again (a full wrap
  // by the modulo reading: 16383 missing).
  const unsigned seqs[] = {16380, 16381, 3, 4, 6, 6};
  Bytes stream{0xFF};
  std::vector<Sent> sent;
  for (unsigned q : seqs) {
    sent.push_back(make_frame(rng, 1, q));
    append(stream, sent.back().bytes);
  }
  const auto d = decode(stream, {});
  ASSERT_EQ(d.rec.frames.size(), 6u);
  ASSERT_EQ(d.rec.gaps.size(), 3u);
  const auto& g0 = d.rec.gaps[0];
  EXPECT_EQ(g0.wire_seq_before, 16381u);
  EXPECT_EQ(g0.wire_seq_after, 3u);
  EXPECT_EQ(g0.sequence_before, 16381u);
  EXPECT_EQ(g0.sequence_after, 16384u + 3u);
  EXPECT_EQ(g0.missing, 5u);
  EXPECT_EQ(g0.accepted_before, 2u);
  EXPECT_EQ(g0.stream_offset, 1 + 2 * wire::frame_size(1));
  EXPECT_EQ(d.rec.gaps[1].missing, 1u);
  EXPECT_EQ(d.rec.gaps[1].accepted_before, 4u);
  EXPECT_EQ(d.rec.gaps[2].missing, 16383u);
  EXPECT_EQ(d.rec.gaps[2].wire_seq_before, 6u);
  EXPECT_EQ(d.rec.gaps[2].wire_seq_after, 6u);
  EXPECT_EQ(d.counters.gaps, 3u);
  EXPECT_EQ(d.counters.frames_missing, 5u + 1u + 16383u);
  EXPECT_EQ(d.rec.frames.back().sequence, 16384u + 6u + 16384u);
  // The gap event comes right before the frame after the gap.
  ASSERT_EQ(d.rec.events.size(), 9u);
  EXPECT_EQ(d.rec.events[2].kind, Event::kGap);
  EXPECT_EQ(d.rec.events[3].kind, Event::kFrame);
  EXPECT_EQ(d.rec.events[3].frame.wire_seq, 3u);
  // Accounting: the unwrapped span of accepted frames = accepted + missing.
  EXPECT_EQ(d.rec.frames.back().sequence - d.rec.frames.front().sequence + 1,
            d.counters.frames_accepted + d.counters.frames_missing);
}

TEST(FrameDecoder, TruncatedFrameMergesWithNextAndBothAreLost) {
  std::mt19937 rng(18);
  Stream s = clean_stream(rng, 4, 5);
  Bytes stream;
  for (std::size_t i = 0; i < 5; ++i) {
    Bytes b = s.sent[i].bytes;
    if (i == 2) b.resize(b.size() - 3);  // last 3 bytes (incl. terminator) lost
    append(stream, b);
  }
  DecoderOptions opt;
  opt.aligned_start = true;
  const auto r = decode(stream, opt);
  ASSERT_EQ(r.rec.frames.size(), 3u);  // 0, 1, 4
  EXPECT_EQ(r.rec.frames[2].wire_seq, 4u);
  EXPECT_EQ(r.counters.rejected_wrong_length, 1u);
  EXPECT_EQ(r.counters.overlong_runs, 1u);
  EXPECT_EQ(r.counters.frames_missing, 2u);
  EXPECT_EQ(r.counters.bytes_discarded, 2 * wire::frame_size(4) - 3);
}

TEST(FrameDecoder, InjectedTerminatorSplitsFrameIntoTwoRejections) {
  std::mt19937 rng(19);
  const Stream s = clean_stream(rng, 8, 4);
  for (std::size_t at = 0; at <= wire::frame_size(8) - 1; ++at) {
    Bytes stream;
    for (std::size_t i = 0; i < 4; ++i) {
      Bytes b = s.sent[i].bytes;
      if (i == 1) b.insert(b.begin() + static_cast<long>(at), 0xFF);
      append(stream, b);
    }
    for (std::size_t k : {std::size_t{0}, std::size_t{8}}) {
      DecoderOptions opt;
      opt.aligned_start = true;
      opt.num_sensors = k;
      const auto r = decode(stream, opt);
      if (at == 0 || at == wire::frame_size(8) - 1) {  // an empty run before or after the intact frame
        EXPECT_EQ(r.counters.frames_accepted, 4u);
        EXPECT_EQ(r.counters.rejected_wrong_length, 1u);
        continue;
      }
      EXPECT_EQ(r.counters.frames_accepted, 3u) << at;
      EXPECT_EQ(r.counters.rejected_wrong_length, 2u) << at;
      EXPECT_EQ(r.counters.frames_missing, 1u);
      ASSERT_EQ(r.rec.frames.size(), 3u);
      EXPECT_EQ(r.rec.frames[2].wire_seq, 3u);
    }
  }
}

TEST(FrameDecoder, EmptyRunsAreWrongLength) {
  DecoderOptions opt;
  const Bytes stream(10, 0xFF);
  const auto r = decode(stream, opt);
  EXPECT_EQ(r.counters.bytes_discarded_at_sync, 1u);
  EXPECT_EQ(r.counters.rejected_wrong_length, 9u);
  EXPECT_EQ(r.counters.bytes_discarded, 10u);
}

TEST(FrameDecoder, OverlongGarbageIsDiscardedWithBoundedMemory) {
  std::mt19937 rng(20);
  for (std::size_t k : {std::size_t{0}, std::size_t{8}}) {
    DecoderOptions opt;
    opt.num_sensors = k;
    FrameDecoder d(opt);
    Recorder rec;
    const Stream a = clean_stream(rng, 8, 3);
    d.feed(a.bytes, rec);
    // 1 MB without a terminator, fed in pieces.
    Bytes garbage(1u << 20);
    for (auto& b : garbage) b = static_cast<std::uint8_t>(rng() % 255);  // never 0xFF
    for (std::size_t pos = 0; pos < garbage.size(); pos += 4096) {
      d.feed(std::span<const std::uint8_t>(garbage.data() + pos, 4096), rec);
      EXPECT_LE(d.pending_bytes(), wire::frame_size(wire::kMaxSensors) - 1);
    }
    expect_invariant(d);
    EXPECT_EQ(d.counters().overlong_runs, 1u);
    EXPECT_EQ(d.counters().rejected_wrong_length, 1u);
    ASSERT_EQ(rec.rejections.size(), 1u);
    EXPECT_TRUE(rec.rejections[0].overlong);
    EXPECT_EQ(rec.rejections[0].stream_offset, a.bytes.size());
    EXPECT_EQ(rec.rejections[0].accepted_before, 3u);
    EXPECT_EQ(d.counters().bytes_discarded, (wire::frame_size(8) - 7) + garbage.size());
    // The terminator after the garbage ends the discarded run; then frames decode again.
    const Stream b = clean_stream(rng, 8, 3, 3, false);
    const Bytes ff{0xFF};
    d.feed(ff, rec);
    d.feed(b.bytes, rec);
    EXPECT_EQ(d.counters().frames_accepted, 6u);
    EXPECT_EQ(d.counters().frames_rejected(), 1u);
    EXPECT_EQ(d.counters().gaps, 0u);
    expect_invariant(d);
  }
}

TEST(FrameDecoder, ReceiveTimeIsThatOfTheFeedCompletingTheFrame) {
  std::mt19937 rng(21);
  const Stream s = clean_stream(rng, 2, 3, 0, false);
  DecoderOptions opt;
  opt.aligned_start = true;
  FrameDecoder d(opt);
  Recorder rec;
  const std::size_t n = wire::frame_size(2);
  d.feed(std::span<const std::uint8_t>(s.bytes.data(), n + 4), rec, 100);  // frame 0 + part of frame 1
  d.feed(std::span<const std::uint8_t>(s.bytes.data() + n + 4, s.bytes.size() - n - 4), rec, 200);
  ASSERT_EQ(rec.frames.size(), 3u);
  EXPECT_EQ(rec.frames[0].receive_time_ns, 100u);
  EXPECT_EQ(rec.frames[1].receive_time_ns, 200u);
  EXPECT_EQ(rec.frames[2].receive_time_ns, 200u);
  EXPECT_GT(steady_now_ns(), 0u);
}

TEST(FrameDecoder, CallableOverloadAndReset) {
  std::mt19937 rng(22);
  const Stream s = clean_stream(rng, 3, 10);
  FrameDecoder d;
  std::size_t frames = 0, gaps = 0;
  d.feed(s.bytes, [&](const RawFrame&) { ++frames; }, [&](const SequenceGap&) { ++gaps; });
  EXPECT_EQ(frames, 10u);
  EXPECT_EQ(gaps, 0u);
  EXPECT_EQ(d.num_sensors(), 3u);
  d.reset();
  EXPECT_EQ(d.counters(), DecoderCounters{});
  EXPECT_EQ(d.num_sensors(), 0u);
  EXPECT_FALSE(d.synchronized());
  d.feed(s.bytes, [&](const RawFrame&) { ++frames; }, [&](const SequenceGap&) { ++gaps; });
  EXPECT_EQ(frames, 20u);
  EXPECT_EQ(gaps, 0u);  // no sequence history across reset
}

TEST(FrameDecoder, NoAllocationWhileDecoding) {
  std::mt19937 rng(23);
  const Stream s = clean_stream(rng, 8, 2000);
  Bytes messy = s.bytes;
  for (int i = 0; i < 200; ++i) messy[rng() % messy.size()] ^= 0x10;
  messy.insert(messy.end(), 5000, 0x33);
  FrameDecoder d;
  struct Counting final : FrameSink {
    std::uint64_t n = 0;
    void on_frame(const RawFrame& f) override { n += f.num_sensors; }
    void on_gap(const SequenceGap& g) override { n += g.missing; }
  } sink;
  CountAllocations counter;
  for (std::size_t pos = 0; pos < messy.size(); pos += 100)
    d.feed(std::span<const std::uint8_t>(messy.data() + pos, std::min<std::size_t>(100, messy.size() - pos)), sink);
  EXPECT_EQ(counter.count(), 0);
  EXPECT_GT(d.counters().frames_accepted, 1500u);
}

// ---------------------------------------------------------------------------------------------------------
// What the checks guarantee.
//
// A body word is sent as an even value in [16384, 49150]: its high byte is 0x40..0xBF, its low byte even,
// so 0xFF never occurs inside a frame. With K fixed (given, or locked by a first good frame) a run is
// accepted only when exactly 6K + 4 bytes lie between two 0xFF, every word is sendable and the CRC-8
// matches. Hence, for a stream of good frames:
//  (1) Any single-bit flip, anywhere in a frame (terminator included), is never accepted: the frame is
//      rejected and counted (twice if the flip made a body byte 0xFF and split it; a flipped terminator
//      merges the frame with the next, so both are lost, one rejection); every other frame is accepted
//      and the loss shows up as a sequence gap. Reason: a flip that keeps the length changes one word;
//      either it leaves the sendable range or it changes the decoded value, and CRC-8 (poly 0x07, which
//      has more than one term) detects every single-bit error.
//  (2) The same holds for any error burst of at most 8 bits (e.g. one byte replaced by any other value):
//      CRC-8 detects every burst up to its degree, and a burst that moves a terminator changes the lengths
//      of the runs on both sides.
//  (3) While K is still being inferred, (1) and (2) hold for flips that do not create a 0xFF. A flip
//      that turns a body byte into 0xFF (0x7F or 0xBF high bytes, 0xFE low bytes) leaves a shorter prefix
//      that is a frame of some smaller K' when its length is 6K' + 4, and such a prefix is accepted
//      whenever its last word happens to equal the CRC of the rest. Give K when it is known.
//  Errors of more than 8 bits spread over one frame are caught only with high probability (range checks,
//  then 1 in 256 by CRC-8); the campaign below therefore uses corruptions covered by (1)/(2), or that
//  change lengths, so that its expectation is exact.

struct FlipCase {
  std::size_t k;
  bool give_k;
};

void PrintTo(const FlipCase& c, std::ostream* os) { *os << "K=" << c.k << (c.give_k ? " given" : " inferred"); }

class SingleBitFlip : public ::testing::TestWithParam<FlipCase> {};

TEST_P(SingleBitFlip, EveryFlipIsRejectedAndNothingElseIsLost) {
  const auto [k, give_k] = GetParam();
  std::mt19937 rng(static_cast<unsigned>(24 + k));
  const Stream s = clean_stream(rng, k, 5, 16382, false);  // seq 16382 16383 0 1 2: across the wrap
  const std::size_t n = wire::frame_size(k);
  DecoderOptions opt;
  opt.aligned_start = true;
  opt.num_sensors = give_k ? k : 0;
  for (std::size_t victim : {std::size_t{1}, std::size_t{2}}) {
    for (std::size_t bit = 0; bit < 8 * n; ++bit) {
      Bytes stream = s.bytes;
      stream[victim * n + bit / 8] ^= static_cast<std::uint8_t>(1u << (bit % 8));
      const auto r = decode(stream, opt);
      const bool terminator = bit / 8 == n - 1;
      const bool made_ff = stream[victim * n + bit / 8] == 0xFF;
      ASSERT_EQ(r.counters.frames_accepted, terminator ? 3u : 4u) << "bit " << bit;
      EXPECT_EQ(r.counters.frames_rejected(), made_ff ? 2u : 1u) << "bit " << bit;
      EXPECT_EQ(r.counters.frames_missing, terminator ? 2u : 1u);
      EXPECT_EQ(r.counters.gaps, 1u);
      // Every accepted frame is one of the sent ones, unaltered, in order.
      std::size_t j = 0;
      for (const RawFrame& f : r.rec.frames) {
        while (j < s.sent.size() && !same_payload(f, s.sent[j])) ++j;
        ASSERT_LT(j, s.sent.size()) << "accepted a frame that was not sent, bit " << bit;
        EXPECT_NE(j, victim);
        ++j;
      }
    }
  }
}

INSTANTIATE_TEST_SUITE_P(K, SingleBitFlip,
                         ::testing::Values(FlipCase{1, true}, FlipCase{1, false}, FlipCase{2, true},
                                           FlipCase{8, true}, FlipCase{8, false}, FlipCase{64, true},
                                           FlipCase{64, false}));

TEST(FrameDecoder, EveryBurstUpTo8BitsIsRejectedWithLockedK) {
  std::mt19937 rng(30);
  const std::size_t k = 8;
  const Stream s = clean_stream(rng, k, 4, 7, false);
  const std::size_t n = wire::frame_size(k);
  DecoderOptions opt;
  opt.aligned_start = true;
  opt.num_sensors = k;
  std::size_t cases = 0;
  // Bursts start in frame 1 (they may run into frame 2); burst length L, first and last bit flipped.
  for (std::size_t start = 0; start < 8 * n; ++start) {
    for (unsigned len = 1; len <= 8; ++len) {
      const unsigned inner = len <= 2 ? 1u : 1u << (len - 2);
      for (unsigned mid = 0; mid < inner; ++mid) {
        Bytes stream = s.bytes;
        std::uint64_t pattern = 1u | (len > 1 ? (std::uint64_t{1} << (len - 1)) | (std::uint64_t{mid} << 1) : 0u);
        for (unsigned b = 0; b < len; ++b)
          if ((pattern >> b) & 1u) {
            const std::size_t bit = n * 8 + start + b;  // MSB-first bit order within the stream
            stream[bit / 8] ^= static_cast<std::uint8_t>(0x80u >> (bit % 8));
          }
        const auto r = decode(stream, opt);
        ++cases;
        ASSERT_LE(r.counters.frames_accepted, 3u);
        ASSERT_GE(r.counters.frames_rejected(), 1u);
        for (const RawFrame& f : r.rec.frames) {
          const bool sent = std::any_of(s.sent.begin(), s.sent.end(), [&](const Sent& x) { return same_payload(f, x); });
          ASSERT_TRUE(sent) << "start " << start << " len " << len << " mid " << mid;
        }
        // Frames 0 and 3 are untouched and always accepted.
        ASSERT_TRUE(std::any_of(r.rec.frames.begin(), r.rec.frames.end(), [&](const RawFrame& f) { return f.wire_seq == 7; }));
        ASSERT_TRUE(std::any_of(r.rec.frames.begin(), r.rec.frames.end(), [&](const RawFrame& f) { return f.wire_seq == 10; }));
        ASSERT_FALSE(std::any_of(r.rec.frames.begin(), r.rec.frames.end(), [&](const RawFrame& f) { return f.wire_seq == 8; }));
      }
    }
  }
  EXPECT_GT(cases, 50000u);
}

TEST(FrameDecoder, FlipsThatKeepTheFramingAreRejectedEvenWhileInferringK) {
  std::mt19937 rng(31);
  for (std::size_t k : {std::size_t{1}, std::size_t{8}}) {
    const Stream s = clean_stream(rng, k, 2, 0, false);
    const std::size_t n = wire::frame_size(k);
    DecoderOptions opt;
    opt.aligned_start = true;  // the first frame is the victim: nothing is locked yet
    for (std::size_t bit = 0; bit < 8 * (n - 1); ++bit) {
      Bytes stream = s.bytes;
      stream[bit / 8] ^= static_cast<std::uint8_t>(1u << (bit % 8));
      if (stream[bit / 8] == 0xFF) continue;  // case (3) above
      const auto r = decode(stream, opt);
      ASSERT_EQ(r.counters.frames_accepted, 1u);
      ASSERT_TRUE(same_payload(r.rec.frames[0], s.sent[1]));
      ASSERT_EQ(r.counters.frames_rejected(), 1u);
    }
  }
}

// ---------------------------------------------------------------------------------------------------------
// Random corruption campaign: every accepted frame must be a sent one, and exactly the frames that arrive
// intact (all their bytes unchanged and preceded by a 0xFF) are accepted, in order.

struct Campaign {
  Bytes stream;
  std::vector<Sent> sent;
  std::vector<bool> intact;
};

// Each frame suffers at most one corruption; an untouched body (6K + 4 bytes) at `body_at` counts as
// intact when a 0xFF precedes and follows it in the final stream (either may be another frame's, an
// injected one, or garbage's).
Campaign corrupt_stream(std::uint32_t seed, std::size_t k, std::size_t frames, std::size_t clean_lead) {
  std::mt19937 rng(seed);
  Campaign c;
  std::vector<std::size_t> body_at;
  constexpr std::size_t kNone = ~std::size_t{0};
  unsigned seq = static_cast<unsigned>(rng() % wire::kSeqModulo);
  for (std::size_t i = 0; i < frames; ++i) {
    c.sent.push_back(make_frame(rng, k, seq));
    seq += 1;
    Bytes b = c.sent.back().bytes;
    const std::size_t n = b.size();
    bool body_unchanged = true;
    const unsigned action = i < clean_lead ? 99u : static_cast<unsigned>(rng() % 20);
    switch (action) {
      case 0: {  // one bit flipped
        const std::size_t at = rng() % n;
        b[at] ^= static_cast<std::uint8_t>(1u << (rng() % 8));
        body_unchanged = at == n - 1;
        break;
      }
      case 1: {  // one byte replaced by another value
        const std::size_t at = rng() % n;
        b[at] = static_cast<std::uint8_t>(b[at] + 1 + rng() % 255);
        body_unchanged = at == n - 1;
        break;
      }
      case 2: {  // one byte lost
        const std::size_t at = rng() % n;
        b.erase(b.begin() + static_cast<long>(at));
        body_unchanged = at == n - 1;
        break;
      }
      case 3:    // one random byte inserted
      case 4: {  // a 0xFF injected
        const std::size_t at = 1 + rng() % (n - 1);
        b.insert(b.begin() + static_cast<long>(at), action == 4 ? std::uint8_t{0xFF} : static_cast<std::uint8_t>(rng()));
        body_unchanged = at == n - 1;
        break;
      }
      case 5: {  // truncated: the tail is lost
        const std::size_t m = rng() % n;
        b.resize(m);
        body_unchanged = m == n - 1;
        break;
      }
      case 6: {  // garbage before the frame (may contain 0xFF, may be long)
        const std::size_t len = rng() % 8 == 0 ? 300 + rng() % 800 : rng() % 60;
        for (std::size_t g = 0; g < len; ++g) c.stream.push_back(static_cast<std::uint8_t>(rng() % 3 == 0 ? 0xFF : rng()));
        break;
      }
      case 7:  // the frame is never sent (a pure sequence gap)
        b.clear();
        body_unchanged = false;
        break;
      case 8:  // a frame of another K, or a burst of terminators before the frame
        if (rng() % 2) {
          b = make_frame(rng, k == 1 ? 2 : k - 1, seq - 1).bytes;
          body_unchanged = false;
        } else {
          c.stream.insert(c.stream.end(), 1 + rng() % 4, 0xFF);
        }
        break;
      default: break;
    }
    body_at.push_back(body_unchanged ? c.stream.size() : kNone);
    append(c.stream, b);
  }
  for (std::size_t i = 0; i < frames; ++i) {
    const std::size_t at = body_at[i], n = wire::frame_size(k);
    c.intact.push_back(at != kNone && at > 0 && c.stream[at - 1] == 0xFF && at + n - 1 < c.stream.size() &&
                       c.stream[at + n - 1] == 0xFF);
  }
  return c;
}

class CorruptionCampaign : public ::testing::TestWithParam<int> {};

TEST_P(CorruptionCampaign, AcceptsExactlyTheIntactFrames) {
  const int param = GetParam();
  const std::size_t k = param == 0 ? 3 : 8;
  const bool give_k = param != 2;
  for (std::uint32_t seed = 100; seed < 104; ++seed) {
    const Campaign c = corrupt_stream(seed * 7 + static_cast<std::uint32_t>(param), k, 5000, give_k ? 0 : 3);
    DecoderOptions opt;
    opt.num_sensors = give_k ? k : 0;
    std::mt19937 rng(seed);
    const auto r = decode_chunked(c.stream, opt, rng, 97);
    std::vector<const Sent*> expected;
    for (std::size_t i = 0; i < c.sent.size(); ++i)
      if (c.intact[i]) expected.push_back(&c.sent[i]);
    ASSERT_GT(expected.size(), 2500u);
    ASSERT_EQ(r.rec.frames.size(), expected.size()) << "seed " << seed;
    for (std::size_t i = 0; i < expected.size(); ++i)
      ASSERT_TRUE(same_payload(r.rec.frames[i], *expected[i])) << "seed " << seed << " frame " << i;
    const auto& cnt = r.counters;
    EXPECT_GT(cnt.frames_rejected(), 500u);
    EXPECT_GT(cnt.rejected_bad_check, 0u);
    EXPECT_GT(cnt.rejected_word_out_of_range, 0u);
    EXPECT_GT(cnt.overlong_runs, 0u);
    // Nothing lost silently: the unwrapped sequence span is exactly accepted + reported missing.
    EXPECT_EQ(r.rec.frames.back().sequence - r.rec.frames.front().sequence + 1,
              cnt.frames_accepted + cnt.frames_missing);
    std::uint64_t missing = 0;
    for (const auto& g : r.rec.gaps) missing += g.missing;
    EXPECT_EQ(missing, cnt.frames_missing);
    // Each frame's unwrapped sequence follows from the sent sequence numbers.
    for (std::size_t i = 1; i < r.rec.frames.size(); ++i) ASSERT_GT(r.rec.frames[i].sequence, r.rec.frames[i - 1].sequence);
  }
}

INSTANTIATE_TEST_SUITE_P(Modes, CorruptionCampaign, ::testing::Values(0, 1, 2));

}  // namespace
