// FrameDecoder: turns the device's byte stream into RawFrames, incrementally.
//
// * Any chunking: feed() takes any number of bytes (one at a time, too) and the events, frames and final
//   counters are the same as for one feed() of the whole stream.
// * Synchronises on the terminator 0xFF. Bytes before the stream's first 0xFF are an unaligned partial
//   frame: discarded and counted as bytes_discarded_at_sync, not as a rejected frame (unless
//   DecoderOptions::aligned_start says the stream starts at a frame boundary).
// * K is given (DecoderOptions::sensors) or inferred from the first good frame and then locked: a frame of
//   another length is rejected as wrong length.
// * A run between terminators that is no acceptable frame (wrong length, a word out of range, bad check)
//   is rejected whole and counted by reason. A run longer than the longest acceptable frame is rejected
//   as soon as it gets too long (overlong) and the rest of it, up to the next 0xFF, is discarded.
// * Sequence gaps (mod 16384) are counted and reported through FrameSink::on_gap before the frame after
//   the gap is delivered: nothing is lost silently.
// * No allocation: a fixed buffer of one largest frame, and one RawFrame that is handed out by reference.
// Full description: docs/protocol.md, "Binary data frames" and "Receiver".
#pragma once

#include "magtrack/export.hpp"

#include <array>
#include <chrono>
#include <concepts>
#include <cstddef>
#include <cstdint>
#include <span>

#include "magtrack/raw_frame.hpp"
#include "magtrack/wire.hpp"

namespace magtrack {

// A discontinuity in the accepted frames' sequence numbers: `missing` frames were sent (by sequence number)
// between two accepted frames but not accepted (lost in transport, rejected, or never sent).
struct MAGTRACK_EXPORT SequenceGap {
  std::uint16_t wire_seq_before = 0;   // last accepted frame before the gap
  std::uint16_t wire_seq_after = 0;    // the frame after the gap (delivered right after this event)
  std::uint64_t sequence_before = 0;   // the same two, unwrapped (RawFrame::sequence)
  std::uint64_t sequence_after = 0;
  std::uint64_t missing = 0;           // sequence_after - sequence_before - 1, 1..16383
  std::uint64_t accepted_before = 0;   // frames this stream had accepted when the gap was found
  std::uint64_t stream_offset = 0;     // byte offset (from the first byte fed) of the frame after the gap
};

// A run of bytes that was discarded as a rejected frame.
struct MAGTRACK_EXPORT Rejection {
  wire::FrameStatus reason = wire::FrameStatus::kWrongLength;
  bool overlong = false;               // wrong length found because the run outgrew the longest frame;
                                       // the rest of it up to the next 0xFF is discarded too
  std::uint64_t bytes = 0;             // run length including its terminator (overlong: bytes so far)
  std::uint64_t accepted_before = 0;   // frames this stream had accepted at that point
  std::uint64_t stream_offset = 0;     // byte offset of the run's first byte
};

struct MAGTRACK_EXPORT DecoderCounters {
  std::uint64_t bytes_fed = 0;
  std::uint64_t bytes_accepted = 0;           // bytes of accepted frames, terminators included
  std::uint64_t bytes_discarded = 0;          // all other decided bytes: sync + rejected runs (+ terminators)
  std::uint64_t bytes_discarded_at_sync = 0;  // of bytes_discarded: the partial frame before the first 0xFF
  std::uint64_t frames_accepted = 0;
  std::uint64_t rejected_wrong_length = 0;    // includes overlong runs and empty runs (0xFF 0xFF)
  std::uint64_t rejected_word_out_of_range = 0;
  std::uint64_t rejected_bad_check = 0;
  std::uint64_t overlong_runs = 0;            // of rejected_wrong_length: runs longer than the longest frame
  std::uint64_t gaps = 0;                     // SequenceGap events
  std::uint64_t frames_missing = 0;           // sum of SequenceGap::missing

  constexpr std::uint64_t frames_rejected() const noexcept {
    return rejected_wrong_length + rejected_word_out_of_range + rejected_bad_check;
  }
  friend constexpr bool operator==(const DecoderCounters&, const DecoderCounters&) = default;
};
// Invariant at any time: bytes_fed == bytes_accepted + bytes_discarded + FrameDecoder::pending_bytes().

// Receives the decoder's output. Called synchronously from feed(); the RawFrame reference is valid only
// during the call (copy it to keep it).
class MAGTRACK_EXPORT FrameSink {
 public:
  virtual ~FrameSink() = default;
  virtual void on_frame(const RawFrame& frame) = 0;
  virtual void on_gap(const SequenceGap& gap) = 0;
  virtual void on_reject(const Rejection& /*rejection*/) {}
};

struct MAGTRACK_EXPORT DecoderOptions {
  std::size_t num_sensors = 0;  // K (1..wire::kMaxSensors); 0: infer from the first good frame, then lock
  SensorMap sensor_map = 0;     // 0: default_sensor_map(K). Nonzero: its popcount is K (and must equal
                                // `sensors` when both are given)
  bool aligned_start = false;   // the stream starts at a frame boundary (e.g. a recording): the bytes
                                // before the first 0xFF are a frame, not a partial one
};

// Nanoseconds on std::chrono::steady_clock, the conventional RawFrame::receive_time_ns.
inline std::uint64_t steady_now_ns() noexcept {
  return static_cast<std::uint64_t>(
      std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch())
          .count());
}

class MAGTRACK_EXPORT FrameDecoder {
 public:
  // Throws magtrack::Error when sensors > wire::kMaxSensors or sensors and sensor_map disagree.
  explicit FrameDecoder(DecoderOptions options = {});

  // Decodes `bytes`, calling `sink` for every frame, gap and rejection completed by them. Frames whose
  // terminator is in `bytes` get receive_time_ns. Throws nothing of its own; what the sink throws passes
  // through (so not noexcept: a collecting sink may run out of memory).
  void feed(std::span<const std::uint8_t> bytes, FrameSink& sink, std::uint64_t receive_time_ns = 0);

  // The same with callables: on_frame(const RawFrame&), on_gap(const SequenceGap&).
  template <class OnFrame, class OnGap>
    requires std::invocable<OnFrame&, const RawFrame&> && std::invocable<OnGap&, const SequenceGap&>
  void feed(std::span<const std::uint8_t> bytes, OnFrame&& on_frame, OnGap&& on_gap,
            std::uint64_t receive_time_ns = 0) {
    struct Adapter final : FrameSink {
      OnFrame& frame_fn;
      OnGap& gap_fn;
      Adapter(OnFrame& f, OnGap& g) : frame_fn(f), gap_fn(g) {}
      void on_frame(const RawFrame& frame) override { frame_fn(frame); }
      void on_gap(const SequenceGap& gap) override { gap_fn(gap); }
    };
    Adapter adapter(on_frame, on_gap);
    feed(bytes, adapter, receive_time_ns);
  }

  const DecoderCounters& counters() const noexcept { return counters_; }
  // K in force: the given one, or the inferred one once locked; 0 before that.
  std::size_t num_sensors() const noexcept { return k_; }
  SensorMap sensor_map() const noexcept { return map_ != 0 ? map_ : default_sensor_map(k_); }
  bool synchronized() const noexcept { return state_ != State::kUnsynced; }
  // Bytes fed but not yet decided (the current run, while it can still become a frame).
  std::size_t pending_bytes() const noexcept { return state_ == State::kRun ? fill_ : 0; }

  // Back to the state after construction (unsynchronised, K unlocked unless given, no sequence history,
  // counters zero), e.g. after a reconnect.
  void reset() noexcept;

 private:
  enum class State : std::uint8_t { kUnsynced, kRun, kDiscard };
  static constexpr std::size_t kBufferSize = wire::frame_size(wire::kMaxSensors) - 1;  // largest body

  std::size_t body_capacity() const noexcept { return k_ != 0 ? wire::frame_size(k_) - 1 : kBufferSize; }
  // Decides the run `body[0..n)` whose terminator has just been seen.
  void finish_run(const std::uint8_t* body, std::size_t n, FrameSink& sink, std::uint64_t receive_time_ns);
  void reject(wire::FrameStatus reason, bool overlong, std::uint64_t bytes, FrameSink& sink);

  DecoderOptions options_;
  std::size_t k_ = 0;               // locked K, 0 while inferring
  SensorMap map_ = 0;               // given map (0: default for k_)
  State state_ = State::kUnsynced;
  std::size_t fill_ = 0;            // bytes of the current run (all in buf_ unless taken from the input)
  std::uint64_t run_start_ = 0;     // stream offset of the current run's first byte
  std::uint64_t offset_ = 0;        // stream offset of the next byte
  bool have_last_ = false;          // a frame has been accepted (last_ is valid)
  std::uint16_t last_wire_seq_ = 0;
  std::uint64_t last_sequence_ = 0;
  DecoderCounters counters_{};
  RawFrame frame_{};
  std::array<std::uint8_t, kBufferSize> buf_{};
};

}  // namespace magtrack
