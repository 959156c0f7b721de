#include "app/ascii_format.hpp"

namespace magtrack::fw::app {

std::size_t append_text(char* out, std::size_t cap, std::size_t pos, const char* text) {
  for (; pos <= cap && *text != '\0'; ++text) {
    if (pos == cap) return cap + 1;
    out[pos++] = *text;
  }
  return pos;
}

std::size_t append_int(char* out, std::size_t cap, std::size_t pos, long v) {
  if (pos > cap) return pos;
  char digits[24];
  std::size_t n = 0;
  const bool negative = v < 0;
  unsigned long u = negative ? 0ul - static_cast<unsigned long>(v) : static_cast<unsigned long>(v);
  do {
    digits[n++] = static_cast<char>('0' + u % 10);
    u /= 10;
  } while (u != 0);
  if (negative) digits[n++] = '-';
  if (pos + n > cap) return cap + 1;
  while (n > 0) out[pos++] = digits[--n];
  return pos;
}

std::size_t format_ascii_frame(unsigned seq, const std::int16_t* xyz, std::size_t k, char* out, std::size_t cap) {
  std::size_t pos = append_int(out, cap, 0, static_cast<long>(seq));
  for (std::size_t i = 0; i < 3 * k; ++i) {
    pos = append_text(out, cap, pos, " ");
    pos = append_int(out, cap, pos, xyz[i]);
  }
  pos = append_text(out, cap, pos, "\r\n");
  return pos > cap ? 0 : pos;
}

}  // namespace magtrack::fw::app
