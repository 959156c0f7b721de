#include "sim/host/link_faults.hpp"

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace magtrack::fw::sim {
namespace {

constexpr std::uint8_t kTerminator = 0xFF;
// The board's reply to `start`: the stream a host asked for begins after it. No frame can hold these
// bytes (in either alignment of its 2-byte words, 'k' or '\r' would be an odd low byte, which no
// sendable word has: docs/protocol.md), so finding them in the output is unambiguous.
constexpr char kStartReply[] = "ok start\r\n";
constexpr std::size_t kStartReplyLength = sizeof kStartReply - 1;
constexpr double kMaxSeconds = 1e6;

// A finite number in [lo, hi], the whole text; false otherwise.
bool parse_number(const std::string& text, double lo, double hi, double& value) {
  if (text.empty()) return false;
  char* end = nullptr;
  errno = 0;
  value = std::strtod(text.c_str(), &end);
  return *end == '\0' && errno == 0 && std::isfinite(value) && value >= lo && value <= hi;
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> parts;
  std::size_t from = 0;
  for (std::size_t at; (at = s.find(sep, from)) != std::string::npos; from = at + 1) parts.push_back(s.substr(from, at - from));
  parts.push_back(s.substr(from));
  return parts;
}

std::uint64_t to_ms(double seconds) { return static_cast<std::uint64_t>(std::llround(seconds * 1000.0)); }

// splitmix64: a small, well-mixed generator; the same seed gives the same faults on every platform.
std::uint64_t next_random(std::uint64_t& state) {
  std::uint64_t z = (state += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

}  // namespace

bool add_fault(const std::string& spec, FaultPlan& plan, std::string& error) {
  const std::vector<std::string> p = split(spec, ':');
  const std::string& kind = p[0];
  const auto bad = [&](const std::string& why) {
    error = "'" + spec + "': " + why;
    return false;
  };
  double a = 0.0, b = 0.0;
  if (kind == "drop" || kind == "garbage") {
    if (p.size() != 2 || !parse_number(p[1], 0.0, 1.0, a)) return bad("expected " + kind + ":RATE, RATE a probability in [0, 1]");
    (kind == "drop" ? plan.drop_rate : plan.garbage_rate) = a;
    return true;
  }
  if (kind == "stall") {
    if (p.size() != 3 || !parse_number(p[1], 0.0, kMaxSeconds, a) || !parse_number(p[2], 0.001, kMaxSeconds, b))
      return bad("expected stall:AT_S:FOR_S, seconds into the stream (AT_S >= 0, FOR_S >= 0.001)");
    plan.stalls.push_back({to_ms(a), to_ms(b)});
    return true;
  }
  if (kind == "disconnect") {
    if (p.size() != 2 || !parse_number(p[1], 0.0, kMaxSeconds, a))
      return bad("expected disconnect:AT_S, seconds into the stream (>= 0)");
    if (plan.disconnect_ms) return bad("the link can disconnect only once");
    plan.disconnect_ms = to_ms(a);
    return true;
  }
  return bad("unknown fault: expected drop:RATE, garbage:RATE, stall:AT_S:FOR_S or disconnect:AT_S");
}

LinkFaults::LinkFaults(const FaultPlan& plan) : plan_(plan), rng_(plan.seed ^ 0x6661756C74735EEDull) {}

double LinkFaults::draw() { return static_cast<double>(next_random(rng_) >> 11) * 0x1.0p-53; }

bool LinkFaults::stalled_at(std::uint64_t t_ms) const {
  for (const FaultPlan::Stall& s : plan_.stalls)
    if (t_ms >= s.at_ms && t_ms < s.at_ms + s.for_ms) return true;
  return false;
}

void LinkFaults::restart() {
  started_ = false;
  matched_ = 0;
  at_boundary_ = true;
  frame_swallowed_ = frame_damaged_ = false;
  disconnected_ = false;
}

void LinkFaults::end_frame(bool terminator_lost) {
  ++counters_.frames_sent;
  if (frame_swallowed_) ++counters_.frames_stalled;
  if (frame_swallowed_ || frame_damaged_) {
    ++counters_.frames_damaged;
    ++counters_.damaged_at_end;
  } else {
    counters_.damaged_at_end = 0;
  }
  frame_swallowed_ = false;
  // Without its terminator this frame's bytes run into the next one's, which the host then loses too.
  frame_damaged_ = terminator_lost;
  at_boundary_ = true;
}

void LinkFaults::apply(const std::uint8_t* bytes, std::size_t n, std::uint64_t now_ms, std::vector<std::uint8_t>& out) {
  for (std::size_t i = 0; i < n && !disconnected_; ++i) {
    const std::uint8_t b = bytes[i];
    if (!started_) {  // the handshake (and the end of an earlier stream) go through untouched
      out.push_back(b);
      matched_ = b == static_cast<std::uint8_t>(kStartReply[matched_]) ? matched_ + 1
                 : b == static_cast<std::uint8_t>(kStartReply[0])      ? 1
                                                                          : 0;
      if (matched_ == kStartReplyLength) {
        started_ = true;
        start_ms_ = now_ms;
        at_boundary_ = true;
      }
      continue;
    }
    const std::uint64_t t = now_ms - start_ms_;
    if (at_boundary_) {  // what happens to this frame as a whole
      at_boundary_ = false;
      if (plan_.disconnect_ms && t >= *plan_.disconnect_ms) {
        disconnected_ = true;
        disconnected_at_ms_ = t;
        break;
      }
      frame_swallowed_ = stalled_at(t);
    }
    bool dropped = false;
    if (!frame_swallowed_) {
      if (plan_.garbage_rate > 0.0 && draw() < plan_.garbage_rate) {
        out.push_back(static_cast<std::uint8_t>(next_random(rng_)));
        ++counters_.garbage_bytes;
        frame_damaged_ = true;
      }
      dropped = plan_.drop_rate > 0.0 && draw() < plan_.drop_rate;
      if (dropped) {
        ++counters_.bytes_dropped;
        frame_damaged_ = true;
      } else {
        out.push_back(b);
      }
    }
    if (b == kTerminator) end_frame(dropped);
  }
}

std::string LinkFaults::report() const {
  const LinkCounters& c = counters_;
  char line[400];
  std::snprintf(line, sizeof line,
                "link: %llu frames sent, %llu damaged by faults (%llu after the last intact frame); %llu bytes "
                "dropped, %llu garbage bytes injected, %llu frames lost in stalls%s",
                static_cast<unsigned long long>(c.frames_sent), static_cast<unsigned long long>(c.frames_damaged),
                static_cast<unsigned long long>(c.damaged_at_end), static_cast<unsigned long long>(c.bytes_dropped),
                static_cast<unsigned long long>(c.garbage_bytes), static_cast<unsigned long long>(c.frames_stalled),
                disconnected_ ? "; disconnected" : "");
  std::string s = line;
  if (disconnected_) {
    std::snprintf(line, sizeof line, " %.3f s into the stream", static_cast<double>(disconnected_at_ms_) / 1000.0);
    s += line;
  }
  return s;
}

}  // namespace magtrack::fw::sim
