// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78, initial and final xor 0xFFFFFFFF), the check of
// recording headers and records (docs/recording.md). Table-driven, slicing by 8 (~2 GB/s), or SSE4.2's
// crc32 instruction where the CPU has it (x86-64); the table is built at compile time. Check value: crc32c("123456789") == 0xE3069283.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>

#if defined(__x86_64__)
#include <nmmintrin.h>
#endif

namespace magtrack::detail {

struct Crc32cTables {
  std::array<std::array<std::uint32_t, 256>, 8> t{};
  constexpr Crc32cTables() {
    for (std::uint32_t i = 0; i < 256; ++i) {
      std::uint32_t c = i;
      for (int b = 0; b < 8; ++b) c = (c & 1u) != 0 ? (c >> 1) ^ 0x82F63B78u : c >> 1;
      t[0][i] = c;
    }
    for (std::size_t s = 1; s < 8; ++s)
      for (std::size_t i = 0; i < 256; ++i) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xFFu];
  }
};
inline constexpr Crc32cTables kCrc32cTables{};

// The table form of crc32c_update (any CPU; also the reference the instruction form is tested against).
inline std::uint32_t crc32c_update_table(std::uint32_t crc, std::span<const std::uint8_t> bytes) noexcept {
  const auto& t = kCrc32cTables.t;
  std::uint32_t c = ~crc;
  const std::uint8_t* p = bytes.data();
  std::size_t n = bytes.size();
  while (n >= 8) {
    const std::uint32_t lo = c ^ (std::uint32_t{p[0]} | std::uint32_t{p[1]} << 8 | std::uint32_t{p[2]} << 16 |
                                  std::uint32_t{p[3]} << 24);
    c = t[7][lo & 0xFFu] ^ t[6][(lo >> 8) & 0xFFu] ^ t[5][(lo >> 16) & 0xFFu] ^ t[4][lo >> 24] ^ t[3][p[4]] ^
        t[2][p[5]] ^ t[1][p[6]] ^ t[0][p[7]];
    p += 8;
    n -= 8;
  }
  while (n-- > 0) c = (c >> 8) ^ t[0][(c ^ *p++) & 0xFFu];
  return ~c;
}

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define MAGTRACK_CRC32C_INSTRUCTION 1
// SSE4.2's crc32 instruction computes this very CRC (Castagnoli, reflected), 8 bytes a step: several
// times the tables' speed, which made the check a tenth of a replayed frame's time.
__attribute__((target("sse4.2"))) inline std::uint32_t crc32c_update_sse42(std::uint32_t crc,
                                                                            std::span<const std::uint8_t> bytes) noexcept {
  std::uint64_t c = ~crc;
  const std::uint8_t* p = bytes.data();
  std::size_t n = bytes.size();
  for (; n >= 8; p += 8, n -= 8) {
    std::uint64_t w = 0;
    std::memcpy(&w, p, 8);  // little-endian, the reflected CRC's byte order
    c = _mm_crc32_u64(c, w);
  }
  auto c32 = static_cast<std::uint32_t>(c);
  for (; n > 0; ++p, --n) c32 = _mm_crc32_u8(c32, *p);
  return ~c32;
}

inline bool cpu_has_sse42() noexcept {
  static const bool has = __builtin_cpu_supports("sse4.2") != 0;
  return has;
}
#endif

// Continues a CRC: crc32c_update(crc32c_update(0, a), b) == crc32c of a then b. Start with 0.
inline std::uint32_t crc32c_update(std::uint32_t crc, std::span<const std::uint8_t> bytes) noexcept {
#ifdef MAGTRACK_CRC32C_INSTRUCTION
  if (cpu_has_sse42()) return crc32c_update_sse42(crc, bytes);
#endif
  return crc32c_update_table(crc, bytes);
}

inline std::uint32_t crc32c(std::span<const std::uint8_t> bytes) noexcept { return crc32c_update(0, bytes); }

}  // namespace magtrack::detail
