// Text output (paper Section 9, "useful for debugging"): one line per frame,
// "<seq> <x0> <y0> <z0> <x1> ... \r\n" in decimal, sensors in sensor-map order.
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::fw::app {

// Appends the decimal form of v to out[pos..]; returns the new position, or cap + 1 if it did not fit.
std::size_t append_int(char* out, std::size_t cap, std::size_t pos, long v);
std::size_t append_text(char* out, std::size_t cap, std::size_t pos, const char* text);

// Formats one frame; returns the length, or 0 when it does not fit in cap bytes.
std::size_t format_ascii_frame(unsigned seq, const std::int16_t* xyz, std::size_t k, char* out, std::size_t cap);

}  // namespace magtrack::fw::app
