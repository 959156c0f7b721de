// magtrack wire format: the binary data frame shared by the firmware and the host.
//
// This header is freestanding (it needs only <cstddef> and <cstdint>, no heap, no exceptions), so the
// STM32 firmware and libmagtrack compile the very same encoder and parser and can never disagree.
//
// Format (paper Section 9, extended by a sequence number and a CRC; documented in docs/protocol.md):
//   * A word is 2 bytes, most significant byte first.
//   * A signed reading v in [-8192, 8191] travels as the word 2 (v + 2^14), which lies in
//     [16384, 49150]: it is even (low byte never 0xFF) and its high byte is 0x40..0xBF (never 0xFF).
//   * An unsigned field u in [0, 16383] travels as the reading v = u - 8192.
//   * frame = word(seq) word(s0x) word(s0y) word(s0z) ... word(s(K-1)z) word(check) 0xFF
//     seq   = frame counter modulo 16384,
//     check = CRC-8 (poly 0x07, init 0x00, no reflection, no final xor) of all preceding frame bytes.
//   * A frame is 6K + 5 bytes (53 for K = 8); 0xFF occurs only as the terminator.
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::wire {

inline constexpr int kReadingMin = -8192;
inline constexpr int kReadingMax = 8191;
inline constexpr unsigned kFieldMax = 16383;   // largest unsigned field (seq, check)
inline constexpr unsigned kSeqModulo = 16384;  // seq wraps here
inline constexpr std::uint8_t kTerminator = 0xFF;
inline constexpr std::size_t kMaxSensors = 64;  // largest K a frame may carry

// Bytes of a frame with k sensors, terminator included.
constexpr std::size_t frame_size(std::size_t k) { return 6 * k + 5; }

// Sensors carried by a frame of n bytes (terminator included), or 0 when n is no valid frame size.
constexpr std::size_t sensors_for_frame_size(std::size_t n) {
  if (n < frame_size(1) || (n - 5) % 6 != 0) return 0;
  const std::size_t k = (n - 5) / 6;
  return k <= kMaxSensors ? k : 0;
}

namespace detail {
// Slicing by 8: kCrc8Slices.v[j][b] is the CRC of byte b followed by j zero bytes (v[0] is the classic
// byte table). The CRC is linear, so 8 bytes fold into one CRC with 8 independent look-ups instead of
// a chain of 8 dependent ones (the chain's load latency was most of the host decoder's time). 2 KiB.
struct Crc8Slices {
  std::uint8_t v[8][256];
};
constexpr Crc8Slices make_crc8_slices() {
  Crc8Slices t{};
  for (unsigned i = 0; i < 256; ++i) {
    unsigned c = i;
    for (int b = 0; b < 8; ++b) c = (c & 0x80u) ? ((c << 1) ^ 0x07u) : (c << 1);
    t.v[0][i] = static_cast<std::uint8_t>(c & 0xFFu);
  }
  for (unsigned j = 1; j < 8; ++j)
    for (unsigned i = 0; i < 256; ++i) t.v[j][i] = t.v[0][t.v[j - 1][i]];
  return t;
}
inline constexpr Crc8Slices kCrc8Slices = make_crc8_slices();

}  // namespace detail

// CRC-8/SMBUS-style: poly 0x07, init 0x00, no reflection, no final xor. crc8("123456789") == 0xF4.
constexpr std::uint8_t crc8(const std::uint8_t* data, std::size_t n, std::uint8_t crc = 0) {
  const auto& t = detail::kCrc8Slices.v;
  std::size_t i = 0;
  for (; i + 8 <= n; i += 8) {
    const std::uint8_t* d = data + i;
    crc = static_cast<std::uint8_t>(t[7][crc ^ d[0]] ^ t[6][d[1]] ^ t[5][d[2]] ^ t[4][d[3]] ^ t[3][d[4]] ^
                                    t[2][d[5]] ^ t[1][d[6]] ^ t[0][d[7]]);
  }
  for (; i < n; ++i) crc = t[0][crc ^ data[i]];
  return crc;
}

// Writes reading v as a word at out[0..1]. Returns false (writing nothing) when v is out of range.
constexpr bool put_reading(int v, std::uint8_t* out) {
  if (v < kReadingMin || v > kReadingMax) return false;
  const unsigned w = 2u * static_cast<unsigned>(v + 16384);
  out[0] = static_cast<std::uint8_t>(w >> 8);
  out[1] = static_cast<std::uint8_t>(w & 0xFFu);
  return true;
}

// Writes unsigned field u (0..16383) as a word. Returns false when u is out of range.
constexpr bool put_field(unsigned u, std::uint8_t* out) {
  if (u > kFieldMax) return false;
  return put_reading(static_cast<int>(u) - 8192, out);
}

// Reads the word at in[0..1] as a reading. Returns false when the word cannot have been sent
// (odd, or outside [16384, 49150]).
constexpr bool get_reading(const std::uint8_t* in, int& v) {
  const unsigned w = (static_cast<unsigned>(in[0]) << 8) | in[1];
  if ((w & 1u) != 0 || w < 16384u || w > 49150u) return false;
  v = static_cast<int>(w / 2u) - 16384;
  return true;
}

constexpr bool get_field(const std::uint8_t* in, unsigned& u) {
  int v = 0;
  if (!get_reading(in, v)) return false;
  u = static_cast<unsigned>(v + 8192);
  return true;
}

// Encodes one frame of k sensors (xyz holds 3k readings, sensor-map order) into out, which must have
// room for frame_size(k) bytes. Returns the bytes written, or 0 when k, seq or any reading is out of
// range (nothing is ever sent that the parser would have to reject or could misread).
constexpr std::size_t encode_frame(unsigned seq, const std::int16_t* xyz, std::size_t k, std::uint8_t* out,
                                   std::size_t capacity) {
  if (k == 0 || k > kMaxSensors || capacity < frame_size(k)) return 0;
  if (!put_field(seq % kSeqModulo, out)) return 0;
  std::size_t pos = 2;
  for (std::size_t i = 0; i < 3 * k; ++i, pos += 2)
    if (!put_reading(xyz[i], out + pos)) return 0;
  const std::uint8_t check = crc8(out, pos);
  put_field(check, out + pos);
  pos += 2;
  out[pos++] = kTerminator;
  return pos;
}

enum class FrameStatus : std::uint8_t {
  kOk = 0,
  kWrongLength,     // byte count between terminators is no frame of the expected K
  kWordOutOfRange,  // a word that no sender can produce (odd, or outside the reading range)
  kBadCheck,        // CRC-8 mismatch
};

constexpr const char* to_string(FrameStatus s) {
  switch (s) {
    case FrameStatus::kOk: return "ok";
    case FrameStatus::kWrongLength: return "wrong length";
    case FrameStatus::kWordOutOfRange: return "word out of range";
    case FrameStatus::kBadCheck: return "bad check";
  }
  return "unknown";
}

// Parses the body of one frame: the n bytes before a terminator (n = 6k + 4). expected_k == 0 infers K
// from n. On kOk, seq, k and xyz[0..3k) are set; xyz must have room for 3 * (expected_k or kMaxSensors).
constexpr FrameStatus parse_frame_body(const std::uint8_t* body, std::size_t n, std::size_t expected_k,
                                       unsigned& seq, std::int16_t* xyz, std::size_t& k) {
  const std::size_t inferred = sensors_for_frame_size(n + 1);
  if (inferred == 0 || (expected_k != 0 && inferred != expected_k)) return FrameStatus::kWrongLength;
  unsigned s = 0;
  if (!get_field(body, s)) return FrameStatus::kWordOutOfRange;
  // The readings without a branch per word (get_reading's test, folded into one flag), so the loop
  // vectorises; xyz may be written on a rejected frame too.
  unsigned out_of_range = 0;
  for (std::size_t i = 0; i < 3 * inferred; ++i) {
    const unsigned w = (static_cast<unsigned>(body[2 + 2 * i]) << 8) | body[3 + 2 * i];
    out_of_range |= (w & 1u) | (w - 16384u > 49150u - 16384u ? 1u : 0u);
    xyz[i] = static_cast<std::int16_t>(static_cast<int>(w / 2u) - 16384);
  }
  if (out_of_range != 0) return FrameStatus::kWordOutOfRange;
  unsigned check = 0;
  if (!get_field(body + n - 2, check)) return FrameStatus::kWordOutOfRange;
  if (check != crc8(body, n - 2)) return FrameStatus::kBadCheck;
  seq = s;
  k = inferred;
  return FrameStatus::kOk;
}

}  // namespace magtrack::wire
