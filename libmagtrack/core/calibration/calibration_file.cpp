// Calibration files (calibration_file.hpp, docs/calibration.md, docs/calibration-image.md): the EEPROM
// image and the raw-count CSV in, the versioned JSON calibration file in and out.
#include "magtrack/calibration_file.hpp"

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <Eigen/LU>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <fstream>
#include <initializer_list>
#include <limits>
#include <sstream>

#include "magtrack/cal_image.hpp"
#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "magtrack/version.hpp"
#include "base/json_parse.hpp"

namespace magtrack {

namespace {

using nlohmann::json;


// Rethrows a reader's error with the path in front.
template <typename F>
auto with_path(const std::filesystem::path& path, F&& f) {
  try {
    return f();
  } catch (const Error& e) {
    throw Error(fmt::format("{}: {}", path.string(), e.what()));
  }
}

}  // namespace

// ---- EEPROM image -----------------------------------------------------------------------------------
bool looks_like_calibration_image(std::span<const std::uint8_t> bytes) {
  return bytes.size() >= 4 && std::equal(bytes.begin(), bytes.begin() + 4, cal_image::kMagic);
}

CalibrationSet read_calibration_image(std::span<const std::uint8_t> bytes, CalibrationImageInfo* info) {
  namespace ci = cal_image;
  ci::Header h;
  const ci::ImageStatus st = ci::check_image(bytes.data(), bytes.size(), h);
  switch (st) {
    case ci::ImageStatus::kOk: break;
    case ci::ImageStatus::kTruncatedHeader:
      throw Error(fmt::format("image: truncated: {} bytes, fewer than the 16-byte header", bytes.size()));
    case ci::ImageStatus::kBadMagic:
      if (std::all_of(bytes.begin(), bytes.end(), [](std::uint8_t b) { return b == 0xFF; }))
        throw Error(fmt::format("image: all {} bytes are 0xFF: an erased EEPROM, it holds no recording (record one "
                                "with 'magtrack-cli acquire' or button P0, then download it)",
                                bytes.size()));
      throw Error(fmt::format("image: bad magic {:02X} {:02X} {:02X} {:02X}, expected \"MTCL\" (not a calibration "
                              "image, or a recording that was never finished)",
                              bytes[0], bytes[1], bytes[2], bytes[3]));
    case ci::ImageStatus::kUnknownVersion:
      throw Error(fmt::format("image: unknown version {} (this library reads version {}{})",
                              bytes[ci::kVersionOffset], ci::kVersion,
                              bytes[ci::kVersionOffset] == 1 ? "; version 1 had no CRC: record again with current "
                                                               "firmware"
                                                             : ""));
    case ci::ImageStatus::kBadK:
      throw Error(fmt::format("image: k = {} sensors, out of range (1..{})", h.k, ci::kMaxSensors));
    case ci::ImageStatus::kMapMismatch:
      throw Error(fmt::format("image: sensor map 0x{:02X} has {} sensors, but k = {}", h.sensor_map,
                              ci::popcount8(h.sensor_map), h.k));
    case ci::ImageStatus::kBadRange:
      throw Error(fmt::format("image: unknown range code {} (0: +-500 uT, 1: +-200 uT)", h.range));
    case ci::ImageStatus::kTooManyRecords:
      throw Error(fmt::format("image: count = {} records, more than the {} a recording can hold", h.count,
                              ci::kMaxRecords));
    case ci::ImageStatus::kTruncated:
      throw Error(fmt::format("image: count = {} records of {} sensors need {} bytes, the image has {} (truncated, "
                              "or count beyond the image)",
                              h.count, h.k, ci::image_bytes(h.k, h.count), bytes.size()));
    case ci::ImageStatus::kBadCrc: {
      const std::uint16_t computed =
          ci::image_crc(h, ci::crc16(bytes.data() + ci::kHeaderBytes, ci::record_bytes(h.k) * h.count));
      throw Error(fmt::format("image: bad CRC: stored 0x{:04X}, computed 0x{:04X} over the header and {} records "
                              "(corrupt bytes)",
                              h.crc, computed, h.count));
    }
  }
  CalibrationSet set(h.k);
  for (unsigned bus = 0; bus < 8; ++bus)
    if (h.sensor_map & (1u << bus)) set.ids.push_back(static_cast<int>(bus));
  set.lsb_per_ut = ci::lsb_per_ut(h.range);
  set.full_scale_ut = ci::full_scale_ut(h.range);
  set.temperature_c = h.temperature == ci::kTemperatureUnknown ? std::numeric_limits<double>::quiet_NaN()
                                                              : 0.1 * static_cast<double>(h.temperature);
  const std::size_t values = 3u * h.k * h.count;
  set.counts.resize(values);
  for (std::size_t i = 0; i < values; ++i)
    set.counts[i] = static_cast<std::int16_t>(ci::get_u16(bytes.data() + ci::kHeaderBytes + 2 * i));
  if (info != nullptr) {
    info->rate_hz = h.rate;
    info->sensor_map = h.sensor_map;
    info->range_code = h.range;
    info->crc = h.crc;
    info->image_bytes = ci::image_bytes(h.k, h.count);
  }
  return set;
}

CalibrationSet load_calibration_image(const std::filesystem::path& path, CalibrationImageInfo* info) {
  const std::string bytes = read_regular_file(path, kMaxCalibrationImageBytes, "calibration image");
  return with_path(path, [&] {
    return read_calibration_image(
        std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size()), info);
  });
}

std::vector<std::uint8_t> make_calibration_image(const CalibrationSet& set, unsigned rate_hz) {
  namespace ci = cal_image;
  const std::size_t kk = set.num_sensors;
  if (kk == 0 || kk > ci::kMaxSensors)
    throw Error(fmt::format("image: {} sensors, an image holds 1..{}", kk, ci::kMaxSensors));
  if (set.counts.size() % (3 * kk) != 0) throw Error("image: the counts are not a whole number of readings");
  const std::size_t nn = set.readings();
  if (nn > ci::kMaxRecords) throw Error(fmt::format("image: {} readings, an image holds at most {}", nn, ci::kMaxRecords));
  if (rate_hz > 0xFFFF) throw Error("image: rate out of range");
  ci::Header h;
  h.k = static_cast<std::uint8_t>(kk);
  for (std::size_t k = 0; k < kk; ++k) {
    const int id = set.ids.empty() ? static_cast<int>(k) : set.ids[k];
    if (id < 0 || id > 7 || (k > 0 && id <= (set.ids.empty() ? static_cast<int>(k) - 1 : set.ids[k - 1])))
      throw Error("image: sensor ids must be distinct bus numbers 0..7 in ascending order (the sensor map's order)");
    h.sensor_map = static_cast<std::uint8_t>(h.sensor_map | (1u << id));
  }
  if (set.lsb_per_ut == ci::lsb_per_ut(ci::kRange500uT)) h.range = ci::kRange500uT;
  else if (set.lsb_per_ut == ci::lsb_per_ut(ci::kRange200uT)) h.range = ci::kRange200uT;
  else throw Error(fmt::format("image: lsb_per_ut {} is neither range (6.6 or 13.2)", set.lsb_per_ut));
  h.rate = static_cast<std::uint16_t>(rate_hz);
  h.count = static_cast<std::uint16_t>(nn);
  if (std::isfinite(set.temperature_c)) {
    const double t = std::round(set.temperature_c * 10.0);
    if (!(t > -32768.0 && t <= 32767.0)) throw Error("image: temperature out of range");
    h.temperature = static_cast<std::int16_t>(t);
  }
  std::vector<std::uint8_t> out(ci::image_bytes(kk, nn));
  for (std::size_t i = 0; i < set.counts.size(); ++i) {
    const int c = set.counts[i];
    if (c < -8192 || c > 8191) throw Error(fmt::format("image: count {} out of the 14-bit range", c));
    ci::put_u16(out.data() + ci::kHeaderBytes + 2 * i, static_cast<std::uint16_t>(set.counts[i]));
  }
  h.crc = ci::image_crc(h, ci::crc16(out.data() + ci::kHeaderBytes, out.size() - ci::kHeaderBytes));
  ci::encode_header(h, out.data());
  return out;
}

// ---- CSV ------------------------------------------------------------------------------------------------
namespace {

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

std::vector<std::string_view> split_commas(std::string_view line) {
  std::vector<std::string_view> out;
  std::size_t start = 0;
  for (;;) {
    const std::size_t comma = line.find(',', start);
    out.push_back(trim(line.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start)));
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
  return out;
}

}  // namespace

namespace {

// "# temperature_c: 35" gives the set its temperature unless the caller gave one; other comments are ignored.
void read_temperature_comment(std::string_view line, std::size_t line_no, double given_c, double& temperature_c) {
  std::string_view rest = trim(line.substr(1));
  constexpr std::string_view key = "temperature_c:";
  if (!rest.starts_with(key)) return;
  rest = trim(rest.substr(key.size()));
  double t = 0.0;
  const char* first = rest.data();
  if (!rest.empty() && *first == '+') ++first;
  const auto r = std::from_chars(first, rest.data() + rest.size(), t);
  if (rest.empty() || r.ec != std::errc() || r.ptr != rest.data() + rest.size() || !std::isfinite(t) || t < -60.0 ||
      t > 150.0)
    throw Error(fmt::format("line {}: '{}' is no temperature (expected '# temperature_c: <degC in -60..150>')", line_no,
                            printable(std::string(rest), 40)));
  if (std::isfinite(given_c)) return;
  if (std::isfinite(temperature_c) && temperature_c != t)
    throw Error(fmt::format("line {}: a second temperature_c ({} C after {} C)", line_no, t, temperature_c));
  temperature_c = t;
}

}  // namespace

CalibrationSet read_calibration_csv(const std::string& text, double lsb_per_ut, double full_scale_ut,
                                    double temperature_c) {
  std::vector<std::string> names;
  CalibrationSet set;
  set.lsb_per_ut = lsb_per_ut;
  set.full_scale_ut = full_scale_ut;
  set.temperature_c = temperature_c;
  std::size_t line_no = 0;
  // A byte-order mark (spreadsheets write one) is not part of the header.
  std::size_t start = text.starts_with("\xEF\xBB\xBF") ? 3 : 0;
  bool header_done = false;
  std::vector<std::int16_t> row;
  while (start < text.size()) {
    std::size_t end = text.find('\n', start);
    if (end == std::string::npos) end = text.size();
    if (end - start > kMaxCalibrationCsvLineBytes)
      throw Error(fmt::format("line {}: longer than {} bytes, the limit for a calibration CSV line (docs/cli.md, Limits)",
                              line_no + 1, kMaxCalibrationCsvLineBytes));
    const std::string_view line = trim(std::string_view(text).substr(start, end - start));
    start = end + 1;
    ++line_no;
    if (!line.empty() && line.front() == '#') {
      read_temperature_comment(line, line_no, temperature_c, set.temperature_c);
      continue;
    }
    if (line.empty()) continue;
    const std::vector<std::string_view> cells = split_commas(line);
    if (!header_done) {
      if (cells.size() % 3 != 0)
        throw Error(fmt::format("line {}: {} {} in the header, expected 3 per sensor (s<id>x,s<id>y,s<id>z, "
                                "e.g. s0x,s0y,s0z,s1x,...)",
                                line_no, cells.size(), cells.size() == 1 ? "column" : "columns"));
      for (std::size_t c = 0; c < cells.size(); ++c) {
        const std::string_view cell = cells[c];
        const char axis = "xyz"[c % 3];
        int id = -1;
        bool ok = cell.size() >= 3 && (cell.front() == 's' || cell.front() == 'S') && cell.back() == axis;
        if (ok) {
          const auto digits = cell.substr(1, cell.size() - 2);
          const auto r = std::from_chars(digits.data(), digits.data() + digits.size(), id);
          ok = r.ec == std::errc() && r.ptr == digits.data() + digits.size() && id >= 0 && id <= 63;
        }
        if (ok && c % 3 != 0 && id != set.ids.back()) ok = false;
        if (!ok)
          throw Error(fmt::format("line {}: column {} is '{}', expected s<id>{}{} (columns s<id>x,s<id>y,s<id>z per "
                                  "sensor, id 0..63, e.g. s0x,s0y,s0z,s1x,...)",
                                  line_no, c + 1, cell, axis,
                                  c % 3 == 0 ? std::string() : fmt::format(" with the id of column {}", c)));
        if (c % 3 == 0) {
          if (std::find(set.ids.begin(), set.ids.end(), id) != set.ids.end())
            throw Error(fmt::format("line {}: sensor id {} appears twice in the header", line_no, id));
          set.ids.push_back(id);
        }
        names.emplace_back(cell);
      }
      set.num_sensors = set.ids.size();
      header_done = true;
      row.resize(cells.size());
      continue;
    }
    if (set.readings() >= kMaxCalibrationCsvRows)
      throw Error(fmt::format("line {}: more than {} readings, the limit for a calibration CSV (docs/cli.md, Limits)",
                              line_no, kMaxCalibrationCsvRows));
    if (cells.size() != names.size())
      throw Error(fmt::format("line {}: {} values, expected {} ({} sensors x 3 axes: {}..{})", line_no, cells.size(),
                              names.size(), set.num_sensors, names.front(), names.back()));
    for (std::size_t c = 0; c < cells.size(); ++c) {
      const std::string_view cell = cells[c];
      int v = 0;
      const char* first = cell.data();
      if (!cell.empty() && *first == '+') ++first;
      const auto r = std::from_chars(first, cell.data() + cell.size(), v);
      if (cell.empty() || r.ec != std::errc() || r.ptr != cell.data() + cell.size())
        throw Error(fmt::format("line {}, column {} ({}): '{}' is not an integer count", line_no, c + 1, names[c],
                                cell));
      if (v < -8192 || v > 8191)
        throw Error(fmt::format("line {}, column {} ({}): {} is outside the 14-bit count range [-8192, 8191]",
                                line_no, c + 1, names[c], v));
      row[c] = static_cast<std::int16_t>(v);
    }
    set.counts.insert(set.counts.end(), row.begin(), row.end());
  }
  if (!header_done) throw Error("no header line (s0x,s0y,s0z,...) and no readings");
  if (set.counts.empty()) throw Error("no readings after the header");
  return set;
}

CalibrationSet load_calibration_csv(const std::filesystem::path& path, double lsb_per_ut, double full_scale_ut,
                                    double temperature_c) {
  const std::string text = read_regular_file(path, kMaxCalibrationCsvBytes, "calibration CSV file");
  return with_path(path, [&] { return read_calibration_csv(text, lsb_per_ut, full_scale_ut, temperature_c); });
}

std::string to_calibration_csv(const CalibrationSet& set) {
  std::string out;
  if (std::isfinite(set.temperature_c)) out += fmt::format("# temperature_c: {}\n", set.temperature_c);
  for (std::size_t k = 0; k < set.num_sensors; ++k) {
    const int id = set.ids.empty() ? static_cast<int>(k) : set.ids[k];
    out += fmt::format("{}s{}x,s{}y,s{}z", k == 0 ? "" : ",", id, id, id);
  }
  out += '\n';
  const std::size_t width = 3 * set.num_sensors;
  for (std::size_t n = 0; n < set.readings(); ++n) {
    for (std::size_t i = 0; i < width; ++i) out += fmt::format("{}{}", i == 0 ? "" : ",", set.counts[n * width + i]);
    out += '\n';
  }
  return out;
}

// ---- Geometry ------------------------------------------------------------------------------------------
CalibrationOptions options_for_array(const SensorArray& array, const CalibrationSet& set, CalibrationOptions options) {
  options.nominal_orientations.clear();
  options.sensor_ids.clear();
  if (set.ids.empty()) {
    if (array.size() != set.num_sensors)
      throw Error(fmt::format("sensor array '{}' has {} sensors, the recording {} (and no sensor ids to match them by)",
                              array.name, array.size(), set.num_sensors));
    for (const auto& s : array.sensors) {
      options.nominal_orientations.push_back(s.orientation);
      options.sensor_ids.push_back(s.id);
    }
    return options;
  }
  options.sensor_ids = set.ids;
  for (std::size_t k = 0; k < set.ids.size(); ++k) {
    const int i = array.index_of(set.ids[k]);
    if (i < 0)
      throw Error(fmt::format("sensor array '{}' has no sensor with id {} (column {} of the recording)", array.name,
                              set.ids[k], k));
    options.nominal_orientations.push_back(array.sensors[static_cast<std::size_t>(i)].orientation);
  }
  return options;
}

// ---- Calibration file (JSON) ------------------------------------------------------------------------------
namespace {

constexpr const char* kFormatName = "magtrack-calibration";

json number_or_null(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

json vec3(const Eigen::Vector3d& v) { return json::array({v(0), v(1), v(2)}); }

// Three numbers, or null when any is unknown (a sigma of a sensor that was not fitted).
json vec3_or_null(const Eigen::Vector3d& v) { return v.allFinite() ? vec3(v) : json(nullptr); }

json mat3(const Eigen::Matrix3d& m) {
  json rows = json::array();
  for (Eigen::Index r = 0; r < 3; ++r) rows.push_back(json::array({m(r, 0), m(r, 1), m(r, 2)}));
  return rows;
}

// Field access with the path of the field in every message.
class Reader {
 public:
  const json& at(const json& obj, const std::string& path, const char* key) const {
    if (!obj.is_object()) throw Error(fmt::format("{}: expected an object", path.empty() ? "(top level)" : path));
    const auto it = obj.find(key);
    if (it == obj.end()) throw Error(fmt::format("{}: missing", join(path, key)));
    return *it;
  }
  // Refuses any key of `obj` not in `allowed`.
  void only(const json& obj, const std::string& path, std::initializer_list<const char*> allowed) const {
    if (!obj.is_object()) throw Error(fmt::format("{}: expected an object", path.empty() ? "(top level)" : path));
    for (auto it = obj.begin(); it != obj.end(); ++it) {
      bool known = false;
      for (const char* a : allowed) known = known || it.key() == a;
      if (!known)
        throw Error(fmt::format("{}: unknown field (misspelt? the fields are listed in docs/calibration.md)",
                                path.empty() ? printable(it.key(), 60) : path + "." + printable(it.key(), 60)));
    }
  }
  static std::string join(const std::string& path, const char* key) {
    return path.empty() ? std::string(key) : path + "." + key;
  }
  double number(const json& obj, const std::string& path, const char* key, bool nullable = false) const {
    const json& v = at(obj, path, key);
    if (nullable && v.is_null()) return std::numeric_limits<double>::quiet_NaN();
    if (!v.is_number()) throw Error(fmt::format("{}: expected a number{}", join(path, key), nullable ? " or null" : ""));
    const double d = v.get<double>();
    if (!std::isfinite(d)) throw Error(fmt::format("{}: not a finite number", join(path, key)));
    return d;
  }
  double positive(const json& obj, const std::string& path, const char* key) const {
    const double d = number(obj, path, key);
    if (!(d > 0.0)) throw Error(fmt::format("{}: {} is not positive", join(path, key), d));
    return d;
  }
  std::size_t count(const json& obj, const std::string& path, const char* key) const {
    const json& v = at(obj, path, key);
    if (!v.is_number_unsigned() && !(v.is_number_integer() && v.get<long long>() >= 0))
      throw Error(fmt::format("{}: expected a non-negative integer", join(path, key)));
    return v.get<std::size_t>();
  }
  long long integer(const json& obj, const std::string& path, const char* key) const {
    const json& v = at(obj, path, key);
    if (!v.is_number_integer()) throw Error(fmt::format("{}: expected an integer", join(path, key)));
    return v.get<long long>();
  }
  bool boolean(const json& obj, const std::string& path, const char* key) const {
    const json& v = at(obj, path, key);
    if (!v.is_boolean()) throw Error(fmt::format("{}: expected true or false", join(path, key)));
    return v.get<bool>();
  }
  std::string string(const json& obj, const std::string& path, const char* key) const {
    const json& v = at(obj, path, key);
    if (!v.is_string()) throw Error(fmt::format("{}: expected a string", join(path, key)));
    return v.get<std::string>();
  }
  std::vector<std::string> strings(const json& obj, const std::string& path, const char* key) const {
    const json& v = at(obj, path, key);
    if (!v.is_array()) throw Error(fmt::format("{}: expected an array of strings", join(path, key)));
    std::vector<std::string> out;
    for (std::size_t i = 0; i < v.size(); ++i) {
      if (!v[i].is_string()) throw Error(fmt::format("{}[{}]: expected a string", join(path, key), i));
      out.push_back(v[i].get<std::string>());
    }
    return out;
  }
  Eigen::Vector3d vector3(const json& obj, const std::string& path, const char* key) const {
    const json& v = at(obj, path, key);
    if (!v.is_array() || v.size() != 3) throw Error(fmt::format("{}: expected 3 numbers", join(path, key)));
    Eigen::Vector3d out;
    for (std::size_t i = 0; i < 3; ++i) {
      if (!v[i].is_number() || !std::isfinite(v[i].get<double>()))
        throw Error(fmt::format("{}: expected 3 finite numbers", join(path, key)));
      out(static_cast<Eigen::Index>(i)) = v[i].get<double>();
    }
    return out;
  }
  // Three non-negative numbers, or null (NaN).
  Eigen::Vector3d sigma3(const json& obj, const std::string& path, const char* key) const {
    if (at(obj, path, key).is_null()) return Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
    const Eigen::Vector3d v = vector3(obj, path, key);
    if (!(v.minCoeff() >= 0.0)) throw Error(fmt::format("{}: a standard error is never negative", join(path, key)));
    return v;
  }
  Eigen::Matrix3d matrix3(const json& obj, const std::string& path, const char* key) const {
    const json& v = at(obj, path, key);
    if (!v.is_array() || v.size() != 3)
      throw Error(fmt::format("{}: expected 3 rows of 3 numbers", join(path, key)));
    Eigen::Matrix3d out;
    for (std::size_t r = 0; r < 3; ++r) {
      if (!v[r].is_array() || v[r].size() != 3)
        throw Error(fmt::format("{}: expected 3 rows of 3 numbers", join(path, key)));
      for (std::size_t c = 0; c < 3; ++c) {
        if (!v[r][c].is_number() || !std::isfinite(v[r][c].get<double>()))
          throw Error(fmt::format("{}[{}][{}]: expected a finite number", join(path, key), r, c));
        out(static_cast<Eigen::Index>(r), static_cast<Eigen::Index>(c)) = v[r][c].get<double>();
      }
    }
    return out;
  }
  Eigen::Matrix3d rotation(const json& obj, const std::string& path, const char* key) const {
    const Eigen::Matrix3d m = matrix3(obj, path, key);
    if (!((m.transpose() * m - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() < 1e-6) || !(m.determinant() > 0.0))
      throw Error(fmt::format("{}: not a rotation matrix (orthonormal with determinant +1)", join(path, key)));
    return m;
  }
};

}  // namespace

std::string calibration_to_json(const Calibration& cal) {
  json j;
  j["format"] = kFormatName;
  j["version"] = kCalibrationFileVersion;
  j["library_version"] = cal.library_version.empty() ? std::string(library_version()) : cal.library_version;
  j["device_serial"] = cal.device_serial;
  j["date"] = cal.date;
  j["temperature_c"] = number_or_null(cal.temperature_c);
  const bool ranged = std::isfinite(cal.temperature_min_c) && std::isfinite(cal.temperature_max_c);
  j["temperature_range_c"] = ranged ? json::array({cal.temperature_min_c, cal.temperature_max_c})
                             : std::isfinite(cal.temperature_c) ? json::array({cal.temperature_c, cal.temperature_c})
                                                                : json(nullptr);
  j["temperature_compensated"] = cal.temperature_compensated;
  j["range"] = {{"lsb_per_ut", cal.lsb_per_ut}, {"full_scale_ut", cal.full_scale_ut}};
  j["field_magnitude_ut"] = cal.field_magnitude_ut;
  j["field_magnitude_given"] = cal.field_magnitude_given;
  j["readings"] = cal.readings;
  j["parameters"] = cal.num_parameters();
  j["accepted"] = cal.accepted;
  j["reasons"] = cal.reasons;
  j["guidance"] = cal.guidance;
  j["reference_orientation"] = mat3(cal.reference_orientation);
  json sensors = json::array();
  for (std::size_t k = 0; k < cal.size(); ++k) {
    const SensorCalibration& s = cal.sensors[k];
    json o;
    o["id"] = cal.ids.size() == cal.size() ? cal.ids[k] : static_cast<int>(k);
    o["offset_counts"] = vec3(s.offset);
    o["T_tesla_per_count"] = mat3(s.T);
    o["R"] = mat3(s.R);
    o["accepted"] = s.accepted;
    o["reasons"] = s.reasons;
    o["derived"] = {{"offset_ut", vec3(s.offset_ut)},
                    {"gain", vec3(s.gain)},
                    {"non_orthogonality_deg", vec3(s.non_orthogonality_deg)},
                    {"euler_deg", vec3(s.euler_deg)},
                    {"mounting_deg", s.mounting_deg},
                    {"sigma_offset_ut", vec3_or_null(s.sigma_offset_ut)},
                    {"sigma_gain", vec3_or_null(s.sigma_gain)},
                    {"sigma_non_orthogonality_deg", vec3_or_null(s.sigma_non_orthogonality_deg)},
                    {"sigma_rotation_deg", vec3_or_null(s.sigma_rotation_deg)}};
    o["temperature"] = {{"offset_drift_ut_per_c", vec3(s.offset_drift_ut_per_c)},
                        {"gain_drift_per_c", vec3(s.gain_drift_per_c)},
                        {"sigma_offset_drift_ut_per_c", vec3_or_null(s.sigma_offset_drift_ut_per_c)},
                        {"sigma_gain_drift_per_c", vec3_or_null(s.sigma_gain_drift_per_c)}};
    o["quality"] = {{"samples", s.samples},
                    {"saturated", s.saturated},
                    {"residual_rms_ut", s.residual_rms_ut},
                    {"alignment_rms_ut", s.alignment_rms_ut},
                    {"coverage", s.coverage},
                    {"condition", number_or_null(s.condition)},
                    {"consistency_t2", number_or_null(s.consistency)},
                    {"consistency_alert", s.consistency_alert},
                    {"iterations", s.iterations}};
    sensors.push_back(std::move(o));
  }
  j["sensors"] = std::move(sensors);
  return j.dump(2) + "\n";
}

Calibration calibration_from_json(const std::string& text) {
  json j;
  try {
    j = detail::parse_json_naming_fields(text);
  } catch (const Error& e) {
    const std::string what = e.what();
    // A syntax error says so; a number out of range names its field (json_parse.hpp).
    throw Error(what.find("JSON parse error") != std::string::npos ? "not valid JSON: " + what : what);
  }
  const Reader rd;
  if (!j.is_object()) throw Error("(top level): expected an object");
  // Unknown fields are refused (a misspelt field would otherwise be ignored silently), as in array files.
  if (!j.contains("version") || !j["version"].is_number_integer() || j["version"].get<long long>() != 1)
    rd.only(j, "", {"format", "version", "library_version", "device_serial", "date", "temperature_c",
                    "temperature_range_c", "temperature_compensated", "range", "field_magnitude_ut",
                    "field_magnitude_given", "readings", "parameters", "accepted", "reasons", "guidance",
                    "reference_orientation", "sensors"});
  else  // version 1: no precision, no temperature range or drift
    rd.only(j, "", {"format", "version", "library_version", "device_serial", "date", "temperature_c", "range",
                    "field_magnitude_ut", "field_magnitude_given", "readings", "parameters", "accepted", "reasons",
                    "reference_orientation", "sensors"});
  if (rd.string(j, "", "format") != kFormatName)
    throw Error(fmt::format("format: expected \"{}\" (not a magtrack calibration file)", kFormatName));
  const long long version = rd.integer(j, "", "version");
  if (version != kCalibrationFileVersion && version != 1)
    throw Error(fmt::format("version: {} is not a version this library reads (1 to {})", version, kCalibrationFileVersion));
  const bool v1 = version == 1;
  Calibration cal;
  cal.library_version = rd.string(j, "", "library_version");
  cal.device_serial = rd.string(j, "", "device_serial");
  cal.date = rd.string(j, "", "date");
  cal.temperature_c = rd.number(j, "", "temperature_c", true);
  cal.temperature_min_c = cal.temperature_max_c = cal.temperature_c;
  if (!v1) {
    const json& tr = rd.at(j, "", "temperature_range_c");
    if (!tr.is_null()) {
      if (!tr.is_array() || tr.size() != 2 || !tr[0].is_number() || !tr[1].is_number() ||
          !std::isfinite(tr[0].get<double>()) || !std::isfinite(tr[1].get<double>()) ||
          tr[0].get<double>() > tr[1].get<double>())
        throw Error("temperature_range_c: expected [lowest, highest] degC, or null");
      cal.temperature_min_c = tr[0].get<double>();
      cal.temperature_max_c = tr[1].get<double>();
      if (!(cal.temperature_c >= cal.temperature_min_c && cal.temperature_c <= cal.temperature_max_c))
        throw Error("temperature_c: not within temperature_range_c");
    } else if (std::isfinite(cal.temperature_c)) {
      throw Error("temperature_range_c: null, but temperature_c is known");
    }
    cal.temperature_compensated = rd.boolean(j, "", "temperature_compensated");
    if (cal.temperature_compensated && !std::isfinite(cal.temperature_c))
      throw Error("temperature_compensated: true, but temperature_c is null");
    cal.guidance = rd.strings(j, "", "guidance");
  }
  const json& range = rd.at(j, "", "range");
  rd.only(range, "range", {"lsb_per_ut", "full_scale_ut"});
  cal.lsb_per_ut = rd.positive(range, "range", "lsb_per_ut");
  cal.full_scale_ut = rd.positive(range, "range", "full_scale_ut");
  cal.field_magnitude_ut = rd.positive(j, "", "field_magnitude_ut");
  cal.field_magnitude_given = rd.boolean(j, "", "field_magnitude_given");
  cal.readings = rd.count(j, "", "readings");
  cal.accepted = rd.boolean(j, "", "accepted");
  cal.reasons = rd.strings(j, "", "reasons");
  cal.reference_orientation = rd.rotation(j, "", "reference_orientation");
  const json& sensors = rd.at(j, "", "sensors");
  if (!sensors.is_array() || sensors.empty() || sensors.size() > 64)
    throw Error("sensors: expected an array of 1 to 64 sensors");
  for (std::size_t k = 0; k < sensors.size(); ++k) {
    const std::string p = fmt::format("sensors[{}]", k);
    const json& o = sensors[k];
    if (!o.is_object()) throw Error(fmt::format("{}: expected an object", p));
    if (v1)
      rd.only(o, p, {"id", "offset_counts", "T_tesla_per_count", "R", "accepted", "reasons", "derived", "quality"});
    else
      rd.only(o, p, {"id", "offset_counts", "T_tesla_per_count", "R", "accepted", "reasons", "derived", "temperature",
                     "quality"});
    SensorCalibration s;
    const long long id = rd.integer(o, p, "id");
    if (id < 0 || id > 63) throw Error(fmt::format("{}.id: {} is no sensor slot (0..63)", p, id));
    if (std::find(cal.ids.begin(), cal.ids.end(), static_cast<int>(id)) != cal.ids.end())
      throw Error(fmt::format("{}.id: {} is used by an earlier sensor too", p, id));
    cal.ids.push_back(static_cast<int>(id));
    s.offset = rd.vector3(o, p, "offset_counts");
    s.T = rd.matrix3(o, p, "T_tesla_per_count");
    if (s.T(0, 1) != 0.0 || s.T(0, 2) != 0.0 || s.T(1, 2) != 0.0)
      throw Error(fmt::format("{}.T_tesla_per_count: not lower triangular", p));
    if (!(s.T.diagonal().minCoeff() > 0.0))
      throw Error(fmt::format("{}.T_tesla_per_count: the diagonal must be positive", p));
    s.R = rd.rotation(o, p, "R");
    if (k == 0 && !((s.R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() < 1e-12))
      throw Error(fmt::format("{}.R: the reference sensor's rotation must be the identity", p));
    s.accepted = rd.boolean(o, p, "accepted");
    s.reasons = rd.strings(o, p, "reasons");
    const std::string pd = p + ".derived";
    const json& d = rd.at(o, p, "derived");
    if (v1)
      rd.only(d, pd, {"offset_ut", "gain", "non_orthogonality_deg", "euler_deg", "mounting_deg"});
    else
      rd.only(d, pd, {"offset_ut", "gain", "non_orthogonality_deg", "euler_deg", "mounting_deg", "sigma_offset_ut",
                      "sigma_gain", "sigma_non_orthogonality_deg", "sigma_rotation_deg"});
    s.offset_ut = rd.vector3(d, pd, "offset_ut");
    s.gain = rd.vector3(d, pd, "gain");
    s.non_orthogonality_deg = rd.vector3(d, pd, "non_orthogonality_deg");
    s.euler_deg = rd.vector3(d, pd, "euler_deg");
    s.mounting_deg = rd.number(d, pd, "mounting_deg");
    if (!v1) {
      s.sigma_offset_ut = rd.sigma3(d, pd, "sigma_offset_ut");
      s.sigma_gain = rd.sigma3(d, pd, "sigma_gain");
      s.sigma_non_orthogonality_deg = rd.sigma3(d, pd, "sigma_non_orthogonality_deg");
      s.sigma_rotation_deg = rd.sigma3(d, pd, "sigma_rotation_deg");
      const std::string pt = p + ".temperature";
      const json& t = rd.at(o, p, "temperature");
      rd.only(t, pt, {"offset_drift_ut_per_c", "gain_drift_per_c", "sigma_offset_drift_ut_per_c",
                      "sigma_gain_drift_per_c"});
      s.offset_drift_ut_per_c = rd.vector3(t, pt, "offset_drift_ut_per_c");
      s.gain_drift_per_c = rd.vector3(t, pt, "gain_drift_per_c");
      // A gain that would reach zero within 1000 C is no drift but a typo.
      if (!(s.gain_drift_per_c.cwiseAbs().maxCoeff() < 1e-3))
        throw Error(fmt::format("{}.gain_drift_per_c: beyond +-0.1 %/C, no sensor drifts that much", pt));
      s.sigma_offset_drift_ut_per_c = rd.sigma3(t, pt, "sigma_offset_drift_ut_per_c");
      s.sigma_gain_drift_per_c = rd.sigma3(t, pt, "sigma_gain_drift_per_c");
      if (!cal.temperature_compensated && (s.offset_drift_ut_per_c != Eigen::Vector3d::Zero() ||
                                           s.gain_drift_per_c != Eigen::Vector3d::Zero()))
        throw Error(fmt::format("{}: drift coefficients, but temperature_compensated is false", pt));
    }
    const std::string pq = p + ".quality";
    const json& q = rd.at(o, p, "quality");
    rd.only(q, pq, {"samples", "saturated", "residual_rms_ut", "alignment_rms_ut", "coverage", "condition",
                    "consistency_t2", "consistency_alert", "iterations"});
    s.samples = rd.count(q, pq, "samples");
    s.saturated = rd.count(q, pq, "saturated");
    s.residual_rms_ut = rd.number(q, pq, "residual_rms_ut");
    s.alignment_rms_ut = rd.number(q, pq, "alignment_rms_ut");
    s.coverage = rd.number(q, pq, "coverage");
    if (s.coverage < 0.0 || s.coverage > 1.0) throw Error(fmt::format("{}.coverage: {} is not in [0, 1]", pq, s.coverage));
    s.condition = rd.number(q, pq, "condition", true);
    s.consistency = rd.number(q, pq, "consistency_t2", true);
    s.consistency_alert = rd.boolean(q, pq, "consistency_alert");
    s.iterations = static_cast<int>(std::clamp<long long>(rd.integer(q, pq, "iterations"), 0, 1 << 30));
    cal.sensors.push_back(std::move(s));
  }
  if (cal.accepted && std::any_of(cal.sensors.begin(), cal.sensors.end(), [](const auto& s) { return !s.accepted; }))
    throw Error("accepted: true, but a sensor is not accepted");
  cal.summary = describe_calibration(cal);
  return cal;
}

void save_calibration(const Calibration& calibration, const std::filesystem::path& path, Overwrite overwrite) {
  write_file_atomically(path, calibration_to_json(calibration), overwrite);
}

Calibration load_calibration(const std::filesystem::path& path) {
  const std::string text = read_regular_file(path, kMaxJsonFileBytes, "calibration file");
  return with_path(path, [&] { return calibration_from_json(text); });
}

}  // namespace magtrack
