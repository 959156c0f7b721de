// iSentek IST8308 3-axis magnetometer: I2C address and register map (register addresses and fields as
// published for the part; see firmware/README.md for the sources and the one open question).
#pragma once

#include <cstdint>

namespace magtrack::fw::drivers::ist8308 {

inline constexpr std::uint8_t kAddress = 0x0C;  // CAD pins low
inline constexpr std::uint8_t kDeviceId = 0x08;  // WAI value

namespace reg {
inline constexpr std::uint8_t kWai = 0x00;      // who am I
inline constexpr std::uint8_t kStr = 0x0C;      // self-test
inline constexpr std::uint8_t kStat = 0x10;     // DRDY bit0, DOR bit1
inline constexpr std::uint8_t kDataXL = 0x11;   // X, Y, Z: little endian int16 at 0x11..0x16
inline constexpr std::uint8_t kActr = 0x20;     // suspend control
inline constexpr std::uint8_t kCntl1 = 0x30;    // NSF[6:5] noise suppression filter
inline constexpr std::uint8_t kCntl2 = 0x31;    // MODE[4:0]
inline constexpr std::uint8_t kCntl3 = 0x32;    // SRST bit0
inline constexpr std::uint8_t kCntl4 = 0x34;    // DR[1:0] dynamic range
inline constexpr std::uint8_t kOsrCntl = 0x41;  // OSR_Y[5:3], OSR_XZ[2:0]
}  // namespace reg

inline constexpr std::uint8_t kStatDrdy = 0x01;
inline constexpr std::uint8_t kStatDor = 0x02;      // a measurement finished before the previous was read
inline constexpr std::uint8_t kSoftReset = 0x01;    // CNTL3 SRST: reads 1 until the reset routine is done
inline constexpr std::uint8_t kActrSuspend = 0x02;  // ACTR SUSPEND_EN: must be 0 to measure
// The reset routine (power-on or SRST) takes at most 50 ms (as the PX4/ArduPilot drivers allow).
inline constexpr std::uint32_t kResetMaxMs = 50;

// CNTL2 MODE values.
inline constexpr std::uint8_t kModeStandby = 0x00;
inline constexpr std::uint8_t kModeSingle = 0x01;
inline constexpr std::uint8_t kModeContinuous10Hz = 0x02;
inline constexpr std::uint8_t kModeContinuous20Hz = 0x04;
inline constexpr std::uint8_t kModeContinuous50Hz = 0x06;
inline constexpr std::uint8_t kModeContinuous100Hz = 0x08;
inline constexpr std::uint8_t kModeContinuous200Hz = 0x0A;

// CNTL4 DR: full scale and sensitivity.
enum class Range : std::uint8_t {
  k500uT = 0,  // +-500 uT, 6.6 LSB/uT
  k200uT = 1,  // +-200 uT, 13.2 LSB/uT
};
// Sensitivity in LSB per 10 uT (integers: 66 and 132).
constexpr int counts_per_10ut(Range r) { return r == Range::k200uT ? 132 : 66; }
constexpr int full_scale_ut(Range r) { return r == Range::k200uT ? 200 : 500; }
// The narrowest range that covers +- ut (the widest beyond it).
constexpr Range range_for_full_scale_ut(unsigned ut) { return ut <= 200 ? Range::k200uT : Range::k500uT; }

// OSRCNTL: the same ratio on X/Z and Y. Higher ratios lower the noise and the highest output rate.
enum class Osr : std::uint8_t { k1 = 0, k2 = 1, k4 = 2, k8 = 3, k16 = 4, k32 = 5 };
// Samples averaged: 1, 2, 4, 8, 16, 32.
constexpr unsigned oversampling_ratio(Osr o) { return 1u << static_cast<unsigned>(o); }
// The highest ratio that does not exceed `ratio` (k1 below 2, k32 from 32 on).
constexpr Osr osr_for_ratio(unsigned ratio) {
  unsigned o = 0;
  while (o < static_cast<unsigned>(Osr::k32) && (2u << o) <= ratio) ++o;
  return static_cast<Osr>(o);
}
constexpr std::uint8_t osr_register(Osr o) {
  return static_cast<std::uint8_t>((static_cast<unsigned>(o) << 3) | static_cast<unsigned>(o));
}
// Highest output rate (Hz) with that ratio: 1000, 500, 333, 200, 100, 50.
constexpr unsigned max_rate_hz(Osr o) {
  constexpr unsigned rates[] = {1000, 500, 333, 200, 100, 50};
  return rates[static_cast<unsigned>(o)];
}

// The highest (least noisy) ratio whose output rate keeps a 25 % margin over `rate_hz`, so that a
// measurement triggered one sampling period earlier has always finished when it is read.
constexpr Osr osr_for_rate(unsigned rate_hz) {
  for (unsigned o = static_cast<unsigned>(Osr::k32);; --o) {
    if (4 * max_rate_hz(static_cast<Osr>(o)) >= 5 * rate_hz || o == 0) return static_cast<Osr>(o);
  }
}
// Time one single measurement takes at that ratio, rounded up, in ms.
constexpr std::uint32_t conversion_ms(Osr o) { return (1000 + max_rate_hz(o) - 1) / max_rate_hz(o); }

// CNTL1 NSF: noise suppression filter strength.
enum class Filter : std::uint8_t { kOff = 0, kLow = 1, kMiddle = 2, kHigh = 3 };
// Filter strength as a level 0 (off) .. 3 (high); higher levels are kHigh.
constexpr Filter filter_for_level(unsigned level) { return static_cast<Filter>(level < 3 ? level : 3); }
constexpr std::uint8_t filter_register(Filter f) { return static_cast<std::uint8_t>(static_cast<unsigned>(f) << 5); }

}  // namespace magtrack::fw::drivers::ist8308
