// Byte layout of recordings (docs/recording.md), shared by the writer and the reader. Little-endian.
//
//   header  = magic(8) u16 major, u16 minor, u32 L, fields(L), u32 crc32c(all before it)
//   field   = u16 tag, u32 n, bytes(n)
//   record  = head: 'M' 'T' 'R' type, u32 n, u64 time_ns; u32 crc32c(head); payload(n);
//             u32 crc32c(head, payload). The head's own check lets a reader resynchronise after damage in
//             linear time and skip a record with a damaged payload whole.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>

#include "crc32c.hpp"
#include "magtrack/recording.hpp"

namespace magtrack::detail {

inline constexpr std::array<std::uint8_t, 8> kRecordingMagic{0x89, 'M', 'T', 'R', 'E', 'C', '\r', '\n'};
inline constexpr std::size_t kHeaderFixedBytes = 16;  // magic, versions, L
inline constexpr std::size_t kCheckBytes = 4;
inline constexpr std::size_t kRecordHeadBytes = 16;   // tag, n, time
inline constexpr std::size_t kRecordPrefixBytes = kRecordHeadBytes + kCheckBytes;  // head and its check
inline constexpr std::size_t kRecordOverhead = kRecordPrefixBytes + kCheckBytes;
inline constexpr std::size_t kEndPayloadBytes = 16;   // u64 chunks, u64 bytes

// Record types (the 4th tag byte).
inline constexpr char kRecordChunk = 'C';
inline constexpr char kRecordEvent = 'E';
inline constexpr char kRecordEnd = 'Z';

// Header field tags.
enum FieldTag : std::uint16_t {
  kFieldDeviceId = 1,
  kFieldTransport = 2,
  kFieldGeometry = 3,
  kFieldCalibration = 4,
  kFieldSoftware = 5,
  kFieldStartUnixNs = 6,    // 8 bytes, signed
  kFieldStartSteadyNs = 7,  // 8 bytes
  kFieldNote = 8,
  kFieldStartsAtFrame = 9,  // 1 byte: 1 when the first chunk's first byte begins a frame (since 1.1)
};

inline void put_u16(std::uint8_t* p, std::uint16_t v) noexcept {
  p[0] = static_cast<std::uint8_t>(v);
  p[1] = static_cast<std::uint8_t>(v >> 8);
}
inline void put_u32(std::uint8_t* p, std::uint32_t v) noexcept {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<std::uint8_t>(v >> (8 * i));
}
inline void put_u64(std::uint8_t* p, std::uint64_t v) noexcept {
  for (int i = 0; i < 8; ++i) p[i] = static_cast<std::uint8_t>(v >> (8 * i));
}
inline std::uint16_t get_u16(const std::uint8_t* p) noexcept {
  return static_cast<std::uint16_t>(p[0] | (p[1] << 8));
}
inline std::uint32_t get_u32(const std::uint8_t* p) noexcept {
  std::uint32_t v = 0;
  for (int i = 3; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}
inline std::uint64_t get_u64(const std::uint8_t* p) noexcept {
  std::uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

// Records of a type this version does not know are accepted up to this size and skipped.
inline constexpr std::size_t kMaxUnknownRecordBytes = std::size_t{1} << 20;

// Writes a record's head and the head's check at p (kRecordPrefixBytes bytes).
inline void put_record_head(std::uint8_t* p, char type, std::uint32_t n, std::uint64_t time_ns) noexcept {
  p[0] = 'M';
  p[1] = 'T';
  p[2] = 'R';
  p[3] = static_cast<std::uint8_t>(type);
  put_u32(p + 4, n);
  put_u64(p + 8, time_ns);
  put_u32(p + kRecordHeadBytes, crc32c(std::span<const std::uint8_t>(p, kRecordHeadBytes)));
}

// The largest payload a record of this type may have (exactly kEndPayloadBytes for the end record).
inline std::size_t record_payload_limit(std::uint8_t type) noexcept {
  switch (static_cast<char>(type)) {
    case kRecordChunk: return kRecordingMaxChunkBytes;
    case kRecordEvent: return kRecordingMaxEventBytes;
    case kRecordEnd: return kEndPayloadBytes;
    default: return kMaxUnknownRecordBytes;
  }
}

// A plausible record head at p (kRecordPrefixBytes available): tag, size limit and head check agree.
inline bool valid_record_head(const std::uint8_t* p) noexcept {
  if (p[0] != 'M' || p[1] != 'T' || p[2] != 'R') return false;
  const std::uint32_t n = get_u32(p + 4);
  if (n > record_payload_limit(p[3])) return false;
  if (static_cast<char>(p[3]) == kRecordEnd && n != kEndPayloadBytes) return false;
  return get_u32(p + kRecordHeadBytes) == crc32c(std::span<const std::uint8_t>(p, kRecordHeadBytes));
}

}  // namespace magtrack::detail
