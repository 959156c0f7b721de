// Calibration input and output files:
//   * the EEPROM calibration image the firmware records (magtrack/cal_image.hpp; docs/calibration-image.md)
//     and a CSV of raw counts (docs/calibration.md), both read into a CalibrationSet;
//   * the calibration file: versioned JSON holding every parameter of a Calibration, its quality figures
//     and metadata (docs/calibration.md, "Calibration file").
// Every reader validates and throws magtrack::Error naming what is wrong ("image: bad CRC ...",
// "line 12, column 5 (s1y): 'abc' is not an integer count", "sensors[3].T_tesla_per_count: not lower
// triangular"); nothing is ever half-read silently.
#pragma once

#include "magtrack/export.hpp"

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

#include "magtrack/calibration.hpp"
#include "magtrack/geometry.hpp"

namespace magtrack {

// ---- EEPROM image -----------------------------------------------------------------------------------
struct MAGTRACK_EXPORT CalibrationImageInfo {
  unsigned rate_hz = 0;          // recording rate, Sa/s
  unsigned sensor_map = 0;       // bit i: sensor on bus i
  unsigned range_code = 0;       // 0: +-500 uT, 1: +-200 uT
  std::uint16_t crc = 0;
  std::size_t image_bytes = 0;   // header + records (the input may be longer: trailing bytes are ignored)
};

// An image (header + records, as the console's `image` command sends it or as read from the EEPROM) ->
// CalibrationSet: counts in record order, ids = the bus numbers of the sensor map (ascending), the range's
// lsb_per_ut and full scale, the temperature (NaN when unknown). Throws magtrack::Error: truncated, bad
// magic, unknown version, k out of range, map/k mismatch, unknown range, count beyond the image, bad CRC.
MAGTRACK_EXPORT CalibrationSet read_calibration_image(std::span<const std::uint8_t> bytes, CalibrationImageInfo* info = nullptr);
MAGTRACK_EXPORT CalibrationSet load_calibration_image(const std::filesystem::path& path, CalibrationImageInfo* info = nullptr);

// The inverse (what the firmware's recorder writes), for tools and tests. The set needs K <= 8, ids empty
// or distinct in 0..7 ascending (the sensor map's bus order), N <= 2000, lsb_per_ut 6.6 or 13.2, counts in
// the 14-bit range. Throws magtrack::Error otherwise.
MAGTRACK_EXPORT std::vector<std::uint8_t> make_calibration_image(const CalibrationSet& set, unsigned rate_hz = 10);

// True when the bytes start with the image magic "MTCL" (how magtrack-calibrate tells an image from a CSV).
MAGTRACK_EXPORT bool looks_like_calibration_image(std::span<const std::uint8_t> bytes);

// ---- CSV of raw counts --------------------------------------------------------------------------------
// A header line naming the columns s<id>x,s<id>y,s<id>z for each sensor (ids distinct, 0..63, e.g.
// s0x,s0y,s0z,s1x,...), then one line per reading of 3K integer counts in [-8192, 8191]. Blank lines and
// lines starting with '#' are ignored; CR LF is accepted. The range and temperature are not in the file:
// the set gets lsb_per_ut / full_scale_ut / temperature_c as passed here.
MAGTRACK_EXPORT CalibrationSet read_calibration_csv(const std::string& text, double lsb_per_ut = 6.6, double full_scale_ut = 500.0,
                                    double temperature_c = std::numeric_limits<double>::quiet_NaN());
MAGTRACK_EXPORT CalibrationSet load_calibration_csv(const std::filesystem::path& path, double lsb_per_ut = 6.6,
                                    double full_scale_ut = 500.0,
                                    double temperature_c = std::numeric_limits<double>::quiet_NaN());
MAGTRACK_EXPORT std::string to_calibration_csv(const CalibrationSet& set);

// ---- Geometry ------------------------------------------------------------------------------------------
// `options` with nominal_orientations and sensor_ids taken from the array, matched to the set's columns by
// id (set.ids; when empty, the set's columns are taken to be the array's sensors in order, and get the
// array's ids). Throws magtrack::Error when an id of the set is not in the array, or (without ids) the
// sizes differ.
MAGTRACK_EXPORT CalibrationOptions options_for_array(const SensorArray& array, const CalibrationSet& set,
                                     CalibrationOptions options = {});

// ---- Calibration file (JSON) ----------------------------------------------------------------------------
// Version 2 adds the standard errors (derived.sigma_*), the temperature range, compensation and drift
// coefficients and the guidance; version 1 files still load (no sigmas: NaN; no drift).
inline constexpr int kCalibrationFileVersion = 2;

MAGTRACK_EXPORT std::string calibration_to_json(const Calibration& calibration);
// Validates everything (types, sizes, finite numbers, T lower-triangular with a positive diagonal, R and
// reference_orientation rotations, R of sensor 0 the identity, ids distinct in 0..63, positive range and
// B0); errors name the field, e.g. "sensors[3].T_tesla_per_count: not lower triangular".
// Calibration::summary is rebuilt from the loaded values (describe_calibration).
MAGTRACK_EXPORT Calibration calibration_from_json(const std::string& text);
MAGTRACK_EXPORT void save_calibration(const Calibration& calibration, const std::filesystem::path& path,
                                      Overwrite overwrite = Overwrite::kRefuse);
MAGTRACK_EXPORT Calibration load_calibration(const std::filesystem::path& path);  // errors start with the path

}  // namespace magtrack
