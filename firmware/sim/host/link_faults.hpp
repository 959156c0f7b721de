// magtrack-fw-sim --fault: a faulty serial link between the simulated board and its host. The board's
// output bytes pass through LinkFaults on their way out (stdout or the TCP connection), which drops
// bytes, injects garbage, stalls and disconnects as planned, seeded, so a run is reproducible. The
// firmware never sees it: it sends as it always does, as a real board does over a bad cable.
//
// The faults act on the stream a host asked for: the link is clean up to the board's `ok start` reply,
// so the host's handshake (stop, id, sensors, start) always gets through, and times count from that
// reply, in board seconds. A stall or a disconnect takes effect at a frame boundary, so the frames it
// loses are whole. Every frame the board sends from then on is counted, and every one a fault touched,
// so a test can check the host's books: decoded + missing + (lost after the last intact frame) = sent.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace magtrack::fw::sim {

struct FaultPlan {
  double drop_rate = 0.0;     // drop:RATE      each byte lost with this probability
  double garbage_rate = 0.0;  // garbage:RATE   a random byte inserted before each byte with this probability
  struct Stall {
    std::uint64_t at_ms = 0, for_ms = 0;
  };
  std::vector<Stall> stalls;                   // stall:AT_S:FOR_S  nothing sent (the frames lost) for FOR_S
                                               // (times: board seconds from the `ok start` reply)
  std::optional<std::uint64_t> disconnect_ms;  // disconnect:AT_S   the link closes (stdio: the program ends)
  std::uint64_t seed = 1;                      // of the drop and garbage draws

  bool any() const { return drop_rate > 0.0 || garbage_rate > 0.0 || !stalls.empty() || disconnect_ms.has_value(); }
};

// Adds one --fault SPEC to the plan; false (with `error` saying why) when SPEC is malformed.
bool add_fault(const std::string& spec, FaultPlan& plan, std::string& error);

struct LinkCounters {
  std::uint64_t frames_sent = 0;      // frames the board sent (terminators) after its `ok start` reply
  std::uint64_t frames_damaged = 0;   // of those, frames a fault touched, a stall swallowed, or that
                                      // followed a lost terminator (the host sees the two as one bad run)
  std::uint64_t damaged_at_end = 0;   // damaged frames after the last intact one (no later frame shows their gap)
  std::uint64_t bytes_dropped = 0;    // by drop:, stalls not included
  std::uint64_t garbage_bytes = 0;    // injected by garbage:
  std::uint64_t frames_stalled = 0;   // swallowed by stalls
};

class LinkFaults {
 public:
  explicit LinkFaults(const FaultPlan& plan);

  // Passes bytes the board sent at board time now_ms through the faults, appending what reaches the host.
  void apply(const std::uint8_t* bytes, std::size_t n, std::uint64_t now_ms, std::vector<std::uint8_t>& out);
  // The link has closed (disconnect:): nothing more reaches the host.
  bool disconnected() const { return disconnected_; }
  // A new host (the next TCP connection): the plan starts again at its `ok start`; the counters go on.
  void restart();

  const LinkCounters& counters() const { return counters_; }
  // One line for stderr: what the board sent and what the faults did to it.
  std::string report() const;

 private:
  double draw();  // uniform in [0, 1)
  bool stalled_at(std::uint64_t t_ms) const;
  void end_frame(bool terminator_lost);

  FaultPlan plan_;
  std::uint64_t rng_;
  bool started_ = false;        // the `ok start` reply has gone out: the stream is on
  std::size_t matched_ = 0;     // bytes of that reply seen so far
  std::uint64_t start_ms_ = 0;  // board time of the reply
  bool at_boundary_ = true;     // the next byte starts a frame
  bool frame_swallowed_ = false, frame_damaged_ = false;
  bool disconnected_ = false;
  std::uint64_t disconnected_at_ms_ = 0;
  LinkCounters counters_;
};

}  // namespace magtrack::fw::sim
