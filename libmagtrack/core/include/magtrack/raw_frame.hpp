// RawFrame: one decoded data frame as the host sees it, before calibration.
//
// Produced by FrameDecoder (frame_decoder.hpp) from the binary wire format (wire.hpp, docs/protocol.md).
// A plain value: fixed capacity (no heap), cheap to copy for the K a device really has only when the
// caller wants a copy (the decoder hands out a const reference to its own frame).
#pragma once

#include "magtrack/export.hpp"

#include <array>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <span>

#include "magtrack/wire.hpp"

namespace magtrack {

// Bit i set: physical sensor slot i is present. The c-th set bit (from bit 0) names the slot that the
// frame's column c belongs to.
using SensorMap = std::uint64_t;
static_assert(wire::kMaxSensors <= 64, "SensorMap has one bit per sensor slot");

// The default map: the K columns are the physical slots 0..K-1.
constexpr SensorMap default_sensor_map(std::size_t k) noexcept {
  return k >= 64 ? ~SensorMap{0} : ((SensorMap{1} << k) - 1u);
}

struct MAGTRACK_EXPORT RawFrame {
  static constexpr std::size_t kMaxSensors = wire::kMaxSensors;

  std::uint16_t wire_seq = 0;          // sequence number as sent, modulo wire::kSeqModulo (14 bit)
  std::uint64_t sequence = 0;          // unwrapped: starts at the first accepted frame's wire_seq and
                                       // advances by the (mod 16384) distance between accepted frames
  std::uint16_t num_sensors = 0;       // K, columns in this frame (1..kMaxSensors)
  SensorMap sensor_map = 0;            // which physical slots the K columns are (popcount == K)
  std::uint64_t receive_time_ns = 0;   // host receive time as given to FrameDecoder::feed (steady clock ns
                                       // by convention; see steady_now_ns())
  std::array<std::int16_t, 3 * kMaxSensors> counts{};  // x0 y0 z0 x1 y1 z1 ...; first 3K are valid

  // The 3K valid raw counts.
  constexpr std::span<const std::int16_t> raw() const noexcept {
    return std::span<const std::int16_t>(counts.data(), std::size_t{3} * std::size_t{num_sensors});
  }
  constexpr std::span<std::int16_t> raw() noexcept {
    return std::span<std::int16_t>(counts.data(), std::size_t{3} * std::size_t{num_sensors});
  }
  // Raw count of column `sensor` (0..K-1), axis 0 = x, 1 = y, 2 = z. No bounds check.
  constexpr std::int16_t count(std::size_t sensor, std::size_t axis) const noexcept {
    return counts[3 * sensor + axis];
  }

  // Equal when every field and the 3K valid counts agree (counts past 3K are ignored).
  friend constexpr bool operator==(const RawFrame& a, const RawFrame& b) noexcept {
    if (a.wire_seq != b.wire_seq || a.sequence != b.sequence || a.num_sensors != b.num_sensors ||
        a.sensor_map != b.sensor_map || a.receive_time_ns != b.receive_time_ns)
      return false;
    const std::size_t n = std::size_t{3} * std::size_t{a.num_sensors};
    for (std::size_t i = 0; i < n && i < a.counts.size(); ++i)
      if (a.counts[i] != b.counts[i]) return false;
    return true;
  }
};

// Physical slot of column c under `map` (the c-th set bit), or kMaxSensors when the map has fewer bits.
constexpr std::size_t sensor_slot(SensorMap map, std::size_t column) noexcept {
  for (std::size_t slot = 0; slot < RawFrame::kMaxSensors; ++slot) {
    if ((map >> slot) & 1u) {
      if (column == 0) return slot;
      --column;
    }
  }
  return RawFrame::kMaxSensors;
}

constexpr std::size_t sensor_count(SensorMap map) noexcept { return static_cast<std::size_t>(std::popcount(map)); }

}  // namespace magtrack
