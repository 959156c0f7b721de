#include "magtrack/frame_decoder.hpp"

#include <cstring>
#include <string>

#include "magtrack/error.hpp"

namespace magtrack {

namespace {

std::size_t given_sensors(const DecoderOptions& o) {
  if (o.num_sensors > wire::kMaxSensors)
    throw Error("FrameDecoder: sensors = " + std::to_string(o.num_sensors) + " exceeds " +
                                std::to_string(wire::kMaxSensors));
  if (o.sensor_map == 0) return o.num_sensors;
  const std::size_t from_map = sensor_count(o.sensor_map);
  if (o.num_sensors != 0 && o.num_sensors != from_map)
    throw Error("FrameDecoder: sensor_map has " + std::to_string(from_map) + " sensors, sensors = " +
                                std::to_string(o.num_sensors));
  return from_map;
}

}  // namespace

FrameDecoder::FrameDecoder(DecoderOptions options) : options_(options) {
  given_sensors(options_);  // validate now
  reset();
}

void FrameDecoder::reset() noexcept {
  k_ = given_sensors(options_);  // validated in the constructor: cannot throw here
  map_ = options_.sensor_map;
  state_ = options_.aligned_start ? State::kRun : State::kUnsynced;
  fill_ = 0;
  run_start_ = 0;
  offset_ = 0;
  have_last_ = false;
  last_wire_seq_ = 0;
  last_sequence_ = 0;
  counters_ = DecoderCounters{};
}

void FrameDecoder::feed(std::span<const std::uint8_t> bytes, FrameSink& sink, std::uint64_t receive_time_ns) {
  const std::uint8_t* p = bytes.data();
  const std::uint8_t* const end = p + bytes.size();
  counters_.bytes_fed += bytes.size();
  while (p != end) {
    const std::size_t avail = static_cast<std::size_t>(end - p);
    const auto* hit = static_cast<const std::uint8_t*>(std::memchr(p, wire::kTerminator, avail));
    const std::size_t seg = hit != nullptr ? static_cast<std::size_t>(hit - p) : avail;  // bytes before 0xFF
    const std::size_t used = hit != nullptr ? seg + 1 : seg;                             // with the 0xFF

    switch (state_) {
      case State::kUnsynced:  // before the stream's first 0xFF
      case State::kDiscard:   // the rest of an overlong run
        counters_.bytes_discarded += used;
        if (state_ == State::kUnsynced) counters_.bytes_discarded_at_sync += used;
        offset_ += used;
        p += used;
        if (hit != nullptr) {
          state_ = State::kRun;
          fill_ = 0;
          run_start_ = offset_;
        }
        break;

      case State::kRun: {
        const std::size_t cap = body_capacity();
        if (fill_ + seg > cap) {
          // Longer than any acceptable frame: reject now, at the byte that made it too long, so the
          // outcome does not depend on where the chunks end; drop the rest up to the next 0xFF.
          const std::size_t take = cap + 1 - fill_;
          offset_ += take;
          p += take;
          fill_ = 0;
          state_ = State::kDiscard;
          ++counters_.overlong_runs;
          reject(wire::FrameStatus::kWrongLength, true, cap + 1, sink);
          break;
        }
        if (hit == nullptr) {
          std::memcpy(buf_.data() + fill_, p, seg);
          fill_ += seg;
          offset_ += seg;
          p = end;
          break;
        }
        const std::uint8_t* body = p;  // whole run in this chunk: parse it in place
        const std::size_t n = fill_ + seg;
        if (fill_ != 0) {
          std::memcpy(buf_.data() + fill_, p, seg);
          body = buf_.data();
        }
        offset_ += used;
        p += used;
        fill_ = 0;
        finish_run(body, n, sink, receive_time_ns);
        run_start_ = offset_;
        break;
      }
    }
  }
}

void FrameDecoder::reject(wire::FrameStatus reason, bool overlong, std::uint64_t bytes, FrameSink& sink) {
  switch (reason) {
    case wire::FrameStatus::kWordOutOfRange: ++counters_.rejected_word_out_of_range; break;
    case wire::FrameStatus::kBadCheck: ++counters_.rejected_bad_check; break;
    case wire::FrameStatus::kWrongLength:
    case wire::FrameStatus::kOk: ++counters_.rejected_wrong_length; break;
  }
  counters_.bytes_discarded += bytes;
  Rejection r;
  r.reason = reason;
  r.overlong = overlong;
  r.bytes = bytes;
  r.accepted_before = counters_.frames_accepted;
  r.stream_offset = run_start_;
  sink.on_reject(r);
}

void FrameDecoder::finish_run(const std::uint8_t* body, std::size_t n, FrameSink& sink,
                              std::uint64_t receive_time_ns) {
  unsigned seq = 0;
  std::size_t k = 0;
  const wire::FrameStatus status = wire::parse_frame_body(body, n, k_, seq, frame_.counts.data(), k);
  if (status != wire::FrameStatus::kOk) {
    reject(status, false, n + 1, sink);
    return;
  }
  if (k_ == 0) k_ = k;  // lock K to the first good frame

  const auto wire_seq = static_cast<std::uint16_t>(seq);
  std::uint64_t sequence = seq;
  if (have_last_) {
    std::uint64_t delta = (seq - last_wire_seq_) & (wire::kSeqModulo - 1u);
    if (delta == 0) delta = wire::kSeqModulo;  // same seq again: read as a full wrap, 16383 missing
    sequence = last_sequence_ + delta;
    if (delta != 1) {
      SequenceGap gap;
      gap.wire_seq_before = last_wire_seq_;
      gap.wire_seq_after = wire_seq;
      gap.sequence_before = last_sequence_;
      gap.sequence_after = sequence;
      gap.missing = delta - 1;
      gap.accepted_before = counters_.frames_accepted;
      gap.stream_offset = run_start_;
      ++counters_.gaps;
      counters_.frames_missing += gap.missing;
      sink.on_gap(gap);
    }
  }
  have_last_ = true;
  last_wire_seq_ = wire_seq;
  last_sequence_ = sequence;

  ++counters_.frames_accepted;
  counters_.bytes_accepted += n + 1;
  frame_.wire_seq = wire_seq;
  frame_.sequence = sequence;
  frame_.num_sensors = static_cast<std::uint16_t>(k);
  frame_.sensor_map = map_ != 0 ? map_ : default_sensor_map(k);
  frame_.receive_time_ns = receive_time_ns;
  sink.on_frame(frame_);
}

}  // namespace magtrack
