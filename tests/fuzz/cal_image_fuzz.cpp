// libFuzzer target: the EEPROM calibration image checks (magtrack/cal_image.hpp, header only, shared with
// the firmware) on arbitrary bytes. Besides the sanitizers, checks that an accepted image is consistent:
// its header fields are in range, its records lie inside the input, re-encoding the header gives the same
// 16 bytes, and the CRC recomputed over the accepted bytes matches. Byte 0 of the input also selects a
// rewrite of the input into a valid image (header fixed up, CRC recomputed), so the records path is
// reached often.
#include <magtrack/cal_image.hpp>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

namespace {

namespace ci = magtrack::cal_image;

[[noreturn]] void fail(const char* what) {
  std::fprintf(stderr, "cal_image_fuzz: %s\n", what);
  std::abort();
}

void check(const std::uint8_t* data, std::size_t n) {
  ci::Header h;
  const ci::ImageStatus s = ci::check_image(data, n, h);
  if (ci::to_string(s) == nullptr) fail("no name for a status");
  if (s != ci::ImageStatus::kOk) return;
  if (h.k == 0 || h.k > ci::kMaxSensors || ci::popcount8(h.sensor_map) != h.k) fail("bad k or map accepted");
  if (h.count > ci::kMaxRecords || ci::image_bytes(h.k, h.count) > n) fail("records beyond the input accepted");
  std::uint8_t again[ci::kHeaderBytes];
  ci::encode_header(h, again);
  if (std::memcmp(again, data, ci::kHeaderBytes) != 0) fail("header does not re-encode to its bytes");
  const std::uint16_t records = ci::crc16(data + ci::kHeaderBytes, ci::record_bytes(h.k) * h.count);
  if (ci::image_crc(h, records) != h.crc) fail("CRC mismatch accepted");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  check(data, size);
  if (size >= 1 + ci::kHeaderBytes && (data[0] & 1u)) {
    // Make it valid: magic, version, a k/map pair from the map byte, a count that fits, the CRC.
    std::vector<std::uint8_t> img(data + 1, data + size);
    ci::Header h;
    h.sensor_map = img[ci::kMapOffset] == 0 ? 1 : img[ci::kMapOffset];
    h.k = static_cast<std::uint8_t>(ci::popcount8(h.sensor_map));
    h.range = static_cast<std::uint8_t>(img[ci::kRangeOffset] & 1u);
    h.rate = ci::get_u16(img.data() + ci::kRateOffset);
    h.temperature = static_cast<std::int16_t>(ci::get_u16(img.data() + ci::kTemperatureOffset));
    const std::size_t fit = (img.size() - ci::kHeaderBytes) / ci::record_bytes(h.k);
    h.count = static_cast<std::uint16_t>(fit < ci::kMaxRecords ? fit : ci::kMaxRecords);
    h.crc = ci::image_crc(h, ci::crc16(img.data() + ci::kHeaderBytes, ci::record_bytes(h.k) * h.count));
    ci::encode_header(h, img.data());
    ci::Header out;
    if (ci::check_image(img.data(), img.size(), out) != ci::ImageStatus::kOk) fail("a valid image is rejected");
    if (out.count != h.count || out.crc != h.crc) fail("fields read back differ");
    // A flipped bit of an accepted image is detected: always, where it leaves the CRC's message the same
    // length (CRC-16 finds every single-bit error); in the count field it changes how many records the
    // CRC covers, so a different message may share the CRC (probability 2^-16; the fuzzer found one,
    // docs/calibration-image.md). There, an accepted image must still be a consistent one (check()).
    const std::size_t bit = (static_cast<std::size_t>(data[0]) * 131u) % (8 * ci::image_bytes(h.k, h.count));
    img[bit / 8] = static_cast<std::uint8_t>(img[bit / 8] ^ (1u << (bit % 8)));
    const bool in_count = bit / 8 == ci::kCountOffset || bit / 8 == ci::kCountOffset + 1;
    if (!in_count && ci::check_image(img.data(), img.size(), out) == ci::ImageStatus::kOk)
      fail("a flipped bit went unnoticed");
    check(img.data(), img.size());
  }
  return 0;
}
