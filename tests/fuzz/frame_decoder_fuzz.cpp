// libFuzzer target: FrameDecoder on arbitrary bytes.
//
// Input: byte 0 selects the options (bits 0-1: 0/1 infer K, 2 K = 8, 3 K = 1 + byte 1 % 64; bit 2:
// aligned_start), byte 1 seeds the chunking, the rest is the stream. Checks, besides the sanitizers:
//  * one feed() of everything and a feed() per random chunk give the same events and counters;
//  * bytes_fed == bytes_accepted + bytes_discarded + pending_bytes(), pending never above one frame;
//  * every accepted frame re-encodes (wire::encode_frame) to 6K + 5 bytes that occur in the input:
//    the decoder delivers nothing that was not in the stream;
//  * sequences increase, gaps add up: last - first + 1 == accepted + missing.
#include <magtrack/frame_decoder.hpp>
#include <magtrack/wire.hpp>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <vector>

namespace {

using namespace magtrack;

[[noreturn]] void fail(const char* what) {
  std::fprintf(stderr, "frame_decoder_fuzz: %s\n", what);
  std::abort();
}

struct Collector final : FrameSink {
  std::vector<RawFrame> frames;
  std::vector<SequenceGap> gaps;
  std::vector<Rejection> rejections;
  void on_frame(const RawFrame& f) override { frames.push_back(f); }
  void on_gap(const SequenceGap& g) override { gaps.push_back(g); }
  void on_reject(const Rejection& r) override { rejections.push_back(r); }
};

bool same(const SequenceGap& a, const SequenceGap& b) {
  return a.wire_seq_before == b.wire_seq_before && a.wire_seq_after == b.wire_seq_after &&
         a.sequence_before == b.sequence_before && a.sequence_after == b.sequence_after && a.missing == b.missing &&
         a.accepted_before == b.accepted_before && a.stream_offset == b.stream_offset;
}
bool same(const Rejection& a, const Rejection& b) {
  return a.reason == b.reason && a.overlong == b.overlong && a.bytes == b.bytes &&
         a.accepted_before == b.accepted_before && a.stream_offset == b.stream_offset;
}

void check_invariant(const FrameDecoder& d) {
  const DecoderCounters& c = d.counters();
  if (c.bytes_fed != c.bytes_accepted + c.bytes_discarded + d.pending_bytes()) fail("byte accounting");
  if (d.pending_bytes() > wire::frame_size(wire::kMaxSensors) - 1) fail("pending bytes above one frame");
  if (c.bytes_discarded_at_sync > c.bytes_discarded) fail("sync discard above discard");
  if (c.overlong_runs > c.rejected_wrong_length) fail("overlong above wrong length");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 2) return 0;
  DecoderOptions opt;
  switch (data[0] & 3u) {
    case 2: opt.num_sensors = 8; break;
    case 3: opt.num_sensors = 1 + data[1] % wire::kMaxSensors; break;
    default: break;
  }
  opt.aligned_start = (data[0] & 4u) != 0;
  const std::span<const std::uint8_t> stream(data + 2, size - 2);

  FrameDecoder whole(opt);
  Collector a;
  whole.feed(stream, a, 7);
  check_invariant(whole);

  FrameDecoder pieces(opt);
  Collector b;
  std::uint32_t lcg = 0x9E3779B9u ^ data[1];
  for (std::size_t pos = 0; pos < stream.size();) {
    lcg = lcg * 1664525u + 1013904223u;
    const std::size_t n = std::min<std::size_t>(stream.size() - pos, (lcg >> 24) % 70);
    pieces.feed(stream.subspan(pos, n), b, 7);
    check_invariant(pieces);
    pos += n;
  }

  if (!(whole.counters() == pieces.counters())) fail("counters depend on chunking");
  if (a.frames.size() != b.frames.size() || a.gaps.size() != b.gaps.size() || a.rejections.size() != b.rejections.size())
    fail("event counts depend on chunking");
  for (std::size_t i = 0; i < a.frames.size(); ++i)
    if (!(a.frames[i] == b.frames[i])) fail("frames depend on chunking");
  for (std::size_t i = 0; i < a.gaps.size(); ++i)
    if (!same(a.gaps[i], b.gaps[i])) fail("gaps depend on chunking");
  for (std::size_t i = 0; i < a.rejections.size(); ++i)
    if (!same(a.rejections[i], b.rejections[i])) fail("rejections depend on chunking");

  const DecoderCounters& c = whole.counters();
  if (c.frames_accepted != a.frames.size() || c.gaps != a.gaps.size() || c.frames_rejected() != a.rejections.size())
    fail("counters disagree with events");
  std::uint64_t missing = 0;
  for (const SequenceGap& g : a.gaps) {
    if (g.missing == 0 || g.missing >= wire::kSeqModulo || g.sequence_after != g.sequence_before + g.missing + 1)
      fail("inconsistent gap");
    missing += g.missing;
  }
  if (missing != c.frames_missing) fail("missing frames do not add up");
  if (!a.frames.empty() &&
      a.frames.back().sequence - a.frames.front().sequence + 1 != c.frames_accepted + c.frames_missing)
    fail("sequence span != accepted + missing");

  std::uint8_t buf[wire::frame_size(wire::kMaxSensors)];
  std::size_t k_seen = 0;
  for (std::size_t i = 0; i < a.frames.size(); ++i) {
    const RawFrame& f = a.frames[i];
    if (f.num_sensors == 0 || f.num_sensors > wire::kMaxSensors) fail("bad K");
    if (k_seen != 0 && f.num_sensors != k_seen) fail("K changed after lock");
    k_seen = f.num_sensors;
    if (opt.num_sensors != 0 && f.num_sensors != opt.num_sensors) fail("K differs from the given one");
    if (f.sensor_map != default_sensor_map(f.num_sensors)) fail("sensor map");
    if (f.receive_time_ns != 7) fail("receive time");
    if (i > 0 && f.sequence <= a.frames[i - 1].sequence) fail("sequence not increasing");
    if (f.sequence % wire::kSeqModulo != f.wire_seq) fail("unwrapped sequence disagrees with wire seq");
    const std::size_t n = wire::encode_frame(f.wire_seq, f.counts.data(), f.num_sensors, buf, sizeof buf);
    if (n != wire::frame_size(f.num_sensors)) fail("accepted frame does not re-encode");
    if (std::search(stream.begin(), stream.end(), buf, buf + n) == stream.end()) fail("accepted frame not in input");
  }
  return 0;
}
