// The EEPROM calibration image: the layout the firmware's recorder (firmware/app/cal_recorder) writes and
// the host reads back (magtrack-calibrate, the `image` console command, docs/calibration-image.md).
//
// This header is freestanding like wire.hpp (only <cstddef> and <cstdint>, no heap, no exceptions), so the
// STM32 firmware and libmagtrack compile the very same layout, CRC and checks.
//
// Layout, version 2 (multi-byte fields little endian):
//   0   "MTCL"   magic; the recorder writes it last, so an interrupted recording never looks valid
//   4   u8 version (2), u8 k (1..8), u8 sensor map (bit i: bus i; popcount == k), u8 range (0: +-500 uT,
//       1: +-200 uT)
//   8   u16 rate (Sa/s), u16 count (records, <= 2000), i16 temperature at the start (0.1 degC,
//       INT16_MIN = unknown)
//   14  u16 crc: CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) of the
//       records (bytes 16 .. 16 + 6 k count), continued over the 16 header bytes with this field zero.
//       Records first, because the recorder updates the CRC as each record goes out and only knows the
//       header (count) at the end; it never reads the EEPROM back.
//   16  count records of k * 3 int16 (sensor-map order, x y z per sensor)
// Version 1 (before the CRC) had the same layout with bytes 14..15 reserved (zero).
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::cal_image {

inline constexpr std::uint8_t kMagic[4] = {'M', 'T', 'C', 'L'};
inline constexpr std::uint8_t kVersion = 2;
inline constexpr std::size_t kHeaderBytes = 16;
inline constexpr std::size_t kMaxSensors = 8;        // one per sensor bus
inline constexpr std::uint16_t kMaxRecords = 2000;   // the paper's N
inline constexpr std::int16_t kTemperatureUnknown = INT16_MIN;
inline constexpr std::uint8_t kRange500uT = 0;
inline constexpr std::uint8_t kRange200uT = 1;

// Byte offsets in the header.
inline constexpr std::size_t kVersionOffset = 4;
inline constexpr std::size_t kKOffset = 5;
inline constexpr std::size_t kMapOffset = 6;
inline constexpr std::size_t kRangeOffset = 7;
inline constexpr std::size_t kRateOffset = 8;
inline constexpr std::size_t kCountOffset = 10;
inline constexpr std::size_t kTemperatureOffset = 12;
inline constexpr std::size_t kCrcOffset = 14;

struct Header {
  std::uint8_t k = 0;
  std::uint8_t sensor_map = 0;
  std::uint8_t range = kRange500uT;
  std::uint16_t rate = 0;
  std::uint16_t count = 0;
  std::int16_t temperature = kTemperatureUnknown;  // 0.1 degC
  std::uint16_t crc = 0;
};

constexpr std::size_t record_bytes(std::size_t k) { return 6 * k; }
constexpr std::size_t image_bytes(std::size_t k, std::size_t count) { return kHeaderBytes + record_bytes(k) * count; }

// IST8308 range code -> nominal sensitivity (LSB/uT) and full scale (uT); 0 for an unknown code.
constexpr double lsb_per_ut(std::uint8_t range) {
  return range == kRange500uT ? 6.6 : (range == kRange200uT ? 13.2 : 0.0);
}
constexpr double full_scale_ut(std::uint8_t range) {
  return range == kRange500uT ? 500.0 : (range == kRange200uT ? 200.0 : 0.0);
}

constexpr unsigned popcount8(std::uint8_t v) {
  unsigned n = 0;
  for (; v != 0; v = static_cast<std::uint8_t>(v & (v - 1u))) ++n;
  return n;
}

// ---- CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor. crc16("123456789") == 0x29B1.
inline constexpr std::uint16_t kCrcInit = 0xFFFF;
namespace detail {
struct Crc16Table {
  std::uint16_t v[256];
};
constexpr Crc16Table make_crc16_table() {
  Crc16Table t{};
  for (unsigned i = 0; i < 256; ++i) {
    unsigned c = i << 8;
    for (int b = 0; b < 8; ++b) c = (c & 0x8000u) ? ((c << 1) ^ 0x1021u) : (c << 1);
    t.v[i] = static_cast<std::uint16_t>(c & 0xFFFFu);
  }
  return t;
}
inline constexpr Crc16Table kCrc16Table = make_crc16_table();
}  // namespace detail

// Continues crc over data[0..n): crc16(b, n2, crc16(a, n1)) == crc16(a ++ b).
constexpr std::uint16_t crc16(const std::uint8_t* data, std::size_t n, std::uint16_t crc = kCrcInit) {
  for (std::size_t i = 0; i < n; ++i)
    crc = static_cast<std::uint16_t>((crc << 8) ^ detail::kCrc16Table.v[((crc >> 8) ^ data[i]) & 0xFFu]);
  return crc;
}

constexpr void put_u16(std::uint8_t* p, std::uint16_t v) {
  p[0] = static_cast<std::uint8_t>(v & 0xFFu);
  p[1] = static_cast<std::uint8_t>(v >> 8);
}
constexpr std::uint16_t get_u16(const std::uint8_t* p) {
  return static_cast<std::uint16_t>(p[0] | (p[1] << 8));
}

// Writes the 16 header bytes (magic, version 2, the fields, h.crc at kCrcOffset).
constexpr void encode_header(const Header& h, std::uint8_t* out) {
  for (std::size_t i = 0; i < 4; ++i) out[i] = kMagic[i];
  out[kVersionOffset] = kVersion;
  out[kKOffset] = h.k;
  out[kMapOffset] = h.sensor_map;
  out[kRangeOffset] = h.range;
  put_u16(out + kRateOffset, h.rate);
  put_u16(out + kCountOffset, h.count);
  put_u16(out + kTemperatureOffset, static_cast<std::uint16_t>(h.temperature));
  put_u16(out + kCrcOffset, h.crc);
}

// The image CRC from the CRC of the records (records_crc = crc16(records) with init kCrcInit) and the
// header fields: continues over the header encoded with crc = 0.
constexpr std::uint16_t image_crc(const Header& h, std::uint16_t records_crc) {
  Header z = h;
  z.crc = 0;
  std::uint8_t bytes[kHeaderBytes] = {};
  encode_header(z, bytes);
  return crc16(bytes, kHeaderBytes, records_crc);
}

enum class ImageStatus : std::uint8_t {
  kOk = 0,
  kTruncatedHeader,  // fewer than 16 bytes
  kBadMagic,         // not "MTCL": no recording (never finished, or not an image)
  kUnknownVersion,   // version other than 2
  kBadK,             // k is 0 or above 8
  kMapMismatch,      // the sensor map does not have exactly k bits set
  kBadRange,         // range code other than 0 or 1
  kTooManyRecords,   // count above 2000
  kTruncated,        // count records do not fit in the bytes given (count beyond the image)
  kBadCrc,           // CRC mismatch: corrupt bytes
};

constexpr const char* to_string(ImageStatus s) {
  switch (s) {
    case ImageStatus::kOk: return "ok";
    case ImageStatus::kTruncatedHeader: return "truncated header";
    case ImageStatus::kBadMagic: return "bad magic";
    case ImageStatus::kUnknownVersion: return "unknown version";
    case ImageStatus::kBadK: return "sensor count out of range";
    case ImageStatus::kMapMismatch: return "sensor map does not match the sensor count";
    case ImageStatus::kBadRange: return "unknown range code";
    case ImageStatus::kTooManyRecords: return "record count above 2000";
    case ImageStatus::kTruncated: return "record count beyond the image";
    case ImageStatus::kBadCrc: return "bad CRC";
  }
  return "unknown";
}

// Decodes and checks the header fields (not the records, not the CRC). `out` is filled as far as read.
constexpr ImageStatus decode_header(const std::uint8_t* data, std::size_t n, Header& out) {
  if (n < kHeaderBytes) return ImageStatus::kTruncatedHeader;
  for (std::size_t i = 0; i < 4; ++i)
    if (data[i] != kMagic[i]) return ImageStatus::kBadMagic;
  out.k = data[kKOffset];
  out.sensor_map = data[kMapOffset];
  out.range = data[kRangeOffset];
  out.rate = get_u16(data + kRateOffset);
  out.count = get_u16(data + kCountOffset);
  out.temperature = static_cast<std::int16_t>(get_u16(data + kTemperatureOffset));
  out.crc = get_u16(data + kCrcOffset);
  if (data[kVersionOffset] != kVersion) return ImageStatus::kUnknownVersion;
  if (out.k == 0 || out.k > kMaxSensors) return ImageStatus::kBadK;
  if (popcount8(out.sensor_map) != out.k) return ImageStatus::kMapMismatch;
  if (out.range != kRange500uT && out.range != kRange200uT) return ImageStatus::kBadRange;
  if (out.count > kMaxRecords) return ImageStatus::kTooManyRecords;
  return ImageStatus::kOk;
}

// Checks a whole image of n bytes (bytes beyond image_bytes(k, count) are ignored: a read-out of the
// whole EEPROM is accepted). On kOk the records are at data + kHeaderBytes.
constexpr ImageStatus check_image(const std::uint8_t* data, std::size_t n, Header& out) {
  const ImageStatus s = decode_header(data, n, out);
  if (s != ImageStatus::kOk) return s;
  if (n < image_bytes(out.k, out.count)) return ImageStatus::kTruncated;
  const std::uint16_t records = crc16(data + kHeaderBytes, record_bytes(out.k) * out.count);
  if (image_crc(out, records) != out.crc) return ImageStatus::kBadCrc;
  return ImageStatus::kOk;
}

}  // namespace magtrack::cal_image
