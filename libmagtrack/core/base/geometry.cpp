// SensorArray: validation and the JSON file format (docs/geometry.md).
#include "magtrack/geometry.hpp"

#include <Eigen/Geometry>
#include <Eigen/SVD>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <fstream>
#include <numbers>
#include <sstream>
#include <system_error>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "json_parse.hpp"

namespace magtrack {
namespace {

using nlohmann::json;

constexpr int kMaxId = 63;                     // physical slots 0..63 (one SensorMap bit each)
constexpr std::size_t kMaxSensorCount = 64;
constexpr double kMinSeparation = 0.1e-3;      // m
constexpr double kRotationTolerance = 1e-6;    // max |R^T R - I| element accepted as a rotation
constexpr const char* kFormat = "magtrack-array";
constexpr int kVersion = 1;

[[noreturn]] void fail(const std::string& field, const std::string& what) {
  throw Error(fmt::format("{}: {}", field, what));
}

std::string sensor_field(std::size_t i, const char* name) { return fmt::format("sensors[{}].{}", i, name); }

// Projects a nearly orthonormal matrix onto the nearest rotation (polar decomposition via SVD).
Eigen::Matrix3d nearest_rotation(const Eigen::Matrix3d& m) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  return svd.matrixU() * svd.matrixV().transpose();
}

// Empty when `r` is a proper rotation (to kRotationTolerance), else the reason.
std::string rotation_problem(const Eigen::Matrix3d& r) {
  if (!r.allFinite()) return "expected finite numbers";
  const double err = (r.transpose() * r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (err > kRotationTolerance)
    return fmt::format("not a rotation (max |R^T R - I| element {:.3g} > {:.0e})", err, kRotationTolerance);
  const double det = r.determinant();
  if (det < 0) return fmt::format("not a rotation (determinant {:.3g}: a reflection)", det);
  return {};
}

// R = Rz(a) Ry(b) Rx(c), angles in degrees (docs/geometry.md).
Eigen::Matrix3d euler_zyx_deg(double a, double b, double c) {
  constexpr double k = std::numbers::pi / 180.0;
  return (Eigen::AngleAxisd(a * k, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(b * k, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(c * k, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

Eigen::Vector3d read_vector3(const json& j, const std::string& field) {
  if (!j.is_array() || j.size() != 3) fail(field, "expected 3 finite numbers");
  Eigen::Vector3d v;
  for (std::size_t i = 0; i < 3; ++i) {
    if (!j[i].is_number()) fail(field, "expected 3 finite numbers");
    v[static_cast<Eigen::Index>(i)] = j[i].get<double>();
    if (!std::isfinite(v[static_cast<Eigen::Index>(i)])) fail(field, "expected 3 finite numbers");
  }
  return v;
}

Eigen::Matrix3d read_matrix3(const json& j, const std::string& field) {
  const char* what = "expected 3 rows of 3 finite numbers (row-major rotation, sensor -> array)";
  if (!j.is_array() || j.size() != 3) fail(field, what);
  Eigen::Matrix3d m;
  for (std::size_t r = 0; r < 3; ++r) {
    const json& row = j[r];
    if (!row.is_array() || row.size() != 3) fail(fmt::format("{}[{}]", field, r), what);
    for (std::size_t c = 0; c < 3; ++c) {
      if (!row[c].is_number()) fail(fmt::format("{}[{}][{}]", field, r, c), "expected a finite number");
      const double x = row[c].get<double>();
      if (!std::isfinite(x)) fail(fmt::format("{}[{}][{}]", field, r, c), "expected a finite number");
      m(static_cast<Eigen::Index>(r), static_cast<Eigen::Index>(c)) = x;
    }
  }
  return m;
}

void check_keys(const json& obj, std::initializer_list<const char*> allowed, const std::string& where) {
  for (auto it = obj.begin(); it != obj.end(); ++it) {
    bool ok = false;
    for (const char* a : allowed) ok = ok || it.key() == a;
    if (!ok) fail(where.empty() ? it.key() : where + "." + it.key(), "unknown field");
  }
}

}  // namespace

int SensorArray::index_of(int id) const {
  for (std::size_t i = 0; i < sensors.size(); ++i)
    if (sensors[i].id == id) return static_cast<int>(i);
  return -1;
}

bool SensorArray::IsValid(std::string* error) const {
  try {
    validate();
  } catch (const Error& e) {
    if (error != nullptr) *error = e.what();
    return false;
  }
  return true;
}

void SensorArray::validate() const {
  if (sensors.size() < 3) fail("sensors", fmt::format("expected at least 3 sensors, got {}", sensors.size()));
  if (sensors.size() > kMaxSensorCount)
    fail("sensors", fmt::format("expected at most {} sensors, got {}", kMaxSensorCount, sensors.size()));
  for (std::size_t i = 0; i < sensors.size(); ++i) {
    const SensorPlacement& s = sensors[i];
    if (s.id < 0 || s.id > kMaxId) fail(sensor_field(i, "id"), fmt::format("expected 0..{}, got {}", kMaxId, s.id));
    for (std::size_t j = 0; j < i; ++j)
      if (sensors[j].id == s.id) fail(sensor_field(i, "id"), fmt::format("duplicate id {} (also sensors[{}])", s.id, j));
    if (!s.position.allFinite()) fail(sensor_field(i, "position"), "expected 3 finite numbers");
    if (const std::string p = rotation_problem(s.orientation); !p.empty()) fail(sensor_field(i, "orientation"), p);
  }
  for (std::size_t i = 0; i < sensors.size(); ++i)
    for (std::size_t j = 0; j < i; ++j) {
      const double d = (sensors[i].position - sensors[j].position).norm();
      if (d < kMinSeparation)
        fail(sensor_field(i, "position"),
             fmt::format("coincides with sensors[{}] ({:.4g} mm apart, minimum 0.1 mm)", j, d * 1e3));
    }
}

SensorArray SensorArray::from_json(const std::string& text) {
  const json doc = detail::parse_json_naming_fields(text);
  if (!doc.is_object()) fail("(document)", "expected a JSON object");
  check_keys(doc, {"format", "version", "name", "units", "description", "sensors"}, "");

  if (!doc.contains("format")) fail("format", "missing (expected \"magtrack-array\")");
  if (!doc["format"].is_string() || doc["format"].get<std::string>() != kFormat)
    fail("format", fmt::format("unknown format {} (expected \"magtrack-array\")", doc["format"].dump()));
  if (!doc.contains("version")) fail("version", "missing (expected 1)");
  if (!doc["version"].is_number_integer() || doc["version"].get<long long>() != kVersion)
    fail("version", fmt::format("unsupported version {} (expected 1)", doc["version"].dump()));
  if (doc.contains("units") && (!doc["units"].is_string() || doc["units"].get<std::string>() != "mm"))
    fail("units", fmt::format("unsupported units {} (expected \"mm\")", doc["units"].dump()));
  if (doc.contains("description") && !doc["description"].is_string()) fail("description", "expected a string");

  SensorArray a;
  if (doc.contains("name")) {
    if (!doc["name"].is_string()) fail("name", "expected a string");
    a.name = doc["name"].get<std::string>();
  }
  if (!doc.contains("sensors")) fail("sensors", "missing");
  const json& list = doc["sensors"];
  if (!list.is_array()) fail("sensors", "expected an array");

  for (std::size_t i = 0; i < list.size(); ++i) {
    const json& js = list[i];
    const std::string where = fmt::format("sensors[{}]", i);
    if (!js.is_object()) fail(where, "expected an object");
    check_keys(js, {"id", "position_mm", "orientation", "orientation_euler_deg", "label"}, where);
    SensorPlacement s;
    if (!js.contains("id")) fail(sensor_field(i, "id"), "missing");
    if (!js["id"].is_number_integer()) fail(sensor_field(i, "id"), "expected an integer");
    const long long id = js["id"].get<long long>();
    if (id < 0 || id > kMaxId) fail(sensor_field(i, "id"), fmt::format("expected 0..{}, got {}", kMaxId, id));
    s.id = static_cast<int>(id);
    if (js.contains("label") && !js["label"].is_string()) fail(sensor_field(i, "label"), "expected a string");

    if (!js.contains("position_mm")) fail(sensor_field(i, "position_mm"), "missing");
    s.position = read_vector3(js["position_mm"], sensor_field(i, "position_mm")) * 1e-3;

    const bool has_matrix = js.contains("orientation");
    const bool has_euler = js.contains("orientation_euler_deg");
    if (has_matrix && has_euler)
      fail(sensor_field(i, "orientation_euler_deg"), "give either \"orientation\" or \"orientation_euler_deg\", not both");
    if (has_matrix) {
      const Eigen::Matrix3d m = read_matrix3(js["orientation"], sensor_field(i, "orientation"));
      if (const std::string p = rotation_problem(m); !p.empty()) fail(sensor_field(i, "orientation"), p);
      s.orientation = nearest_rotation(m);
    } else if (has_euler) {
      const Eigen::Vector3d e = read_vector3(js["orientation_euler_deg"], sensor_field(i, "orientation_euler_deg"));
      s.orientation = euler_zyx_deg(e[0], e[1], e[2]);
    }
    a.sensors.push_back(s);
  }

  // Same checks as validate(), but naming the JSON fields.
  try {
    a.validate();
  } catch (const Error& e) {
    std::string msg = e.what();
    const std::string from = ".position:";
    if (const auto p = msg.find(from); p != std::string::npos) msg.replace(p, from.size(), ".position_mm:");
    throw Error(msg);
  }
  return a;
}

SensorArray SensorArray::load(const std::filesystem::path& path) {
  const std::string text = read_regular_file(path, kMaxJsonFileBytes, "sensor array file");
  try {
    return from_json(text);
  } catch (const Error& e) {
    throw Error(fmt::format("{}: {}", path.string(), e.what()));
  }
}

std::string SensorArray::to_json() const {
  validate();
  // Written by hand (one sensor per line) so the files stay readable and diff well; numbers use
  // nlohmann's shortest round-trip formatting.
  auto num = [](double x) { return json(x).dump(); };
  std::string out = "{\n";
  out += fmt::format("  \"format\": \"{}\",\n  \"version\": {},\n  \"name\": {},\n  \"units\": \"mm\",\n", kFormat,
                     kVersion, json(name).dump());
  out += "  \"sensors\": [\n";
  for (std::size_t i = 0; i < sensors.size(); ++i) {
    const SensorPlacement& s = sensors[i];
    const Eigen::Vector3d p = s.position * 1e3;
    out += fmt::format("    {{\"id\": {}, \"position_mm\": [{}, {}, {}]", s.id, num(p[0]), num(p[1]), num(p[2]));
    if (s.orientation != Eigen::Matrix3d::Identity()) {
      out += ",\n     \"orientation\": [";
      for (Eigen::Index r = 0; r < 3; ++r)
        out += fmt::format("{}[{}, {}, {}]", r == 0 ? "" : ", ", num(s.orientation(r, 0)), num(s.orientation(r, 1)),
                           num(s.orientation(r, 2)));
      out += "]";
    }
    out += i + 1 < sensors.size() ? "},\n" : "}\n";
  }
  out += "  ]\n}\n";
  return out;
}

void SensorArray::save(const std::filesystem::path& path, Overwrite overwrite) const {
  write_file_atomically(path, to_json(), overwrite);
}

SensorArray SensorArray::paper_3_plus_5() {
  SensorArray a;
  a.name = "paper-3x5";
  constexpr double r = 12e-3;
  // Board A (z = 0): ids 0..2 on a 12 mm circle at 90, 210, 330 degrees (written exactly: 12 cos 30 = 6 sqrt 3).
  const double c30 = 6e-3 * std::numbers::sqrt3;
  a.sensors.push_back({0, Eigen::Vector3d(0.0, r, 0.0), Eigen::Matrix3d::Identity()});
  a.sensors.push_back({1, Eigen::Vector3d(-c30, -0.5 * r, 0.0), Eigen::Matrix3d::Identity()});
  a.sensors.push_back({2, Eigen::Vector3d(c30, -0.5 * r, 0.0), Eigen::Matrix3d::Identity()});
  // Board B (z = 16 mm): ids 3..7 at the centre and on the +x, +y, -x, -y axes at 12 mm.
  constexpr double zb = 16e-3;
  const double xy[5][2] = {{0, 0}, {r, 0}, {0, r}, {-r, 0}, {0, -r}};
  for (int i = 0; i < 5; ++i)
    a.sensors.push_back({3 + i, Eigen::Vector3d(xy[i][0], xy[i][1], zb), Eigen::Matrix3d::Identity()});
  return a;
}

SensorArray SensorArray::grid(int nx, int ny, double pitch, double z, int layers, double layer_gap) {
  if (nx < 1 || ny < 1 || layers < 1 || layers > 2 || !(pitch > 0) || !std::isfinite(pitch) || !std::isfinite(z) ||
      !std::isfinite(layer_gap))
    throw Error("SensorArray::grid: need nx, ny >= 1, layers 1 or 2, a positive pitch and finite heights");
  SensorArray a;
  a.name = layers == 1 ? fmt::format("grid-{}x{}", nx, ny) : fmt::format("grid-{}x{}x2", nx, ny);
  for (int l = 0; l < layers; ++l)
    for (int j = 0; j < ny; ++j)
      for (int i = 0; i < nx; ++i)
        a.sensors.push_back({static_cast<int>(a.sensors.size()),
                             Eigen::Vector3d((i - 0.5 * (nx - 1)) * pitch, (j - 0.5 * (ny - 1)) * pitch, z + l * layer_gap),
                             Eigen::Matrix3d::Identity()});
  a.validate();
  return a;
}

}  // namespace magtrack
