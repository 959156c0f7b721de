// FrameDecoder throughput: bytes of frames per second on one core.
// Target: >= 200 MB/s for K = 8 (53-byte frames) on a Release build. Run e.g.
//   build/release/bench/decode_bench --benchmark_repetitions=10 --benchmark_report_aggregates_only=true
#include <magtrack/frame_decoder.hpp>
#include <magtrack/wire.hpp>

#include <benchmark/benchmark.h>

#include <algorithm>
#include <cstdint>
#include <random>
#include <vector>

namespace {

using namespace magtrack;

// 1 MiB or so of consecutive frames of k sensors with random readings.
std::vector<std::uint8_t> make_stream(std::size_t k, std::size_t frames) {
  std::mt19937 rng(42);
  std::uniform_int_distribution<int> d(wire::kReadingMin, wire::kReadingMax);
  std::vector<std::uint8_t> out(frames * wire::frame_size(k) + 1);
  out[0] = wire::kTerminator;  // sync
  std::vector<std::int16_t> xyz(3 * k);
  std::size_t pos = 1;
  for (std::size_t i = 0; i < frames; ++i) {
    for (auto& v : xyz) v = static_cast<std::int16_t>(d(rng));
    pos += wire::encode_frame(static_cast<unsigned>(i), xyz.data(), k, out.data() + pos, out.size() - pos);
  }
  return out;
}

// What a consumer does at least: touch the frame.
struct SumSink final : FrameSink {
  std::int64_t sum = 0;
  std::uint64_t gaps = 0;
  void on_frame(const RawFrame& f) override { sum += f.counts[0] + static_cast<std::int64_t>(f.sequence); }
  void on_gap(const SequenceGap& g) override { gaps += g.missing; }
};

// state.range(0): K; state.range(1): chunk size in bytes fed per feed() (0: the whole buffer at once).
void BM_Decode(benchmark::State& state) {
  const auto k = static_cast<std::size_t>(state.range(0));
  const auto chunk = static_cast<std::size_t>(state.range(1));
  const std::size_t frames = (1u << 20) / wire::frame_size(k);
  const std::vector<std::uint8_t> stream = make_stream(k, frames);
  SumSink sink;
  std::uint64_t accepted = 0;
  for (auto _ : state) {
    FrameDecoder decoder(DecoderOptions{k, 0, false});
    if (chunk == 0) {
      decoder.feed(stream, sink, 1);
    } else {
      for (std::size_t pos = 0; pos < stream.size(); pos += chunk) {
        const std::size_t n = std::min(chunk, stream.size() - pos);
        decoder.feed(std::span<const std::uint8_t>(stream.data() + pos, n), sink, 1);
      }
    }
    accepted += decoder.counters().frames_accepted;
    benchmark::DoNotOptimize(sink.sum);
  }
  if (accepted != frames * static_cast<std::uint64_t>(state.iterations()) || sink.gaps != 0)
    state.SkipWithError("decoder dropped frames");
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) * static_cast<std::int64_t>(stream.size()));
  state.counters["frames/s"] = benchmark::Counter(static_cast<double>(accepted), benchmark::Counter::kIsRate);
}

}  // namespace

// K = 8 is the quoted case: whole buffer, 4 KiB reads (a USB transfer), 64-byte reads (a full-speed
// USB packet, every frame split across feeds), and single bytes (worst case).
BENCHMARK(BM_Decode)->ArgNames({"K", "chunk"})->Args({8, 0})->Args({8, 4096})->Args({8, 64})->Args({8, 1});
BENCHMARK(BM_Decode)->ArgNames({"K", "chunk"})->Args({1, 0})->Args({64, 0});
