// Pacing a stream in wall-clock time, as the raw-file source, the in-process simulation and the
// recording replay do: when frame n of a fixed-rate stream is due, and a wait for a due moment that never
// sleeps past the read's timeout (so a paced read still returns kTimeout in time). Internal.
#pragma once

#include <chrono>
#include <cstdint>
#include <thread>

namespace magtrack::io_detail {

// Steady-clock ns at which frame `n` of a stream that started at `start_ns` at `rate_hz` is due.
inline std::uint64_t frame_due_ns(std::uint64_t start_ns, std::uint64_t n, double rate_hz) noexcept {
  return start_ns + static_cast<std::uint64_t>(static_cast<double>(n) * 1e9 / rate_hz);
}

// With `now_ns` the steady clock now: true when `due_ns` has come, after sleeping until it when it is at
// most `timeout` away; false, after sleeping `timeout`, when it is further (the read times out).
inline bool sleep_until_due(std::uint64_t now_ns, std::uint64_t due_ns, std::chrono::microseconds timeout) noexcept {
  if (now_ns >= due_ns) return true;
  const auto wait = std::chrono::nanoseconds(due_ns - now_ns);
  if (wait > timeout) {
    std::this_thread::sleep_for(timeout);
    return false;
  }
  std::this_thread::sleep_for(wait);
  return true;
}

}  // namespace magtrack::io_detail
