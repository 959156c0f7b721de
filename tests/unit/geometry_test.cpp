// SensorArray: JSON round trip, the paper layout, and one error (naming its field) per kind of bad input.
#include "magtrack/geometry.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <string>

#include "magtrack/error.hpp"
#include "scratch_dir.hpp"

namespace magtrack {
namespace {

using ::testing::HasSubstr;

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

std::string from_json_error(const std::string& text) {
  return error_of([&] { SensorArray::from_json(text); });
}

// A valid document with one sensor entry replaced by `bad` (sensors[3]).
std::string with_sensor3(const std::string& bad) {
  return R"({"format": "magtrack-array", "version": 1, "name": "t", "units": "mm", "sensors": [
    {"id": 0, "position_mm": [0, 0, 0]},
    {"id": 1, "position_mm": [10, 0, 0]},
    {"id": 2, "position_mm": [0, 10, 0]},
    )" + bad + R"(]})";
}

std::filesystem::path temp_path(const std::string& name) {
  return magtrack::testing::test_scratch("magtrack_geometry_test_") / name;
}

TEST(SensorArray, PaperLayoutIsAsDocumented) {
  const SensorArray a = SensorArray::paper_3_plus_5();
  ASSERT_EQ(a.size(), 8u);
  EXPECT_NO_THROW(a.validate());
  for (int i = 0; i < 8; ++i) EXPECT_EQ(a.sensors[static_cast<std::size_t>(i)].id, i);
  const double pi = std::acos(-1.0);
  const double board_a_deg[3] = {90, 210, 330};
  for (std::size_t i = 0; i < 3; ++i) {
    const double t = board_a_deg[i] * pi / 180.0;
    EXPECT_LT((a.sensors[i].position - Eigen::Vector3d(12e-3 * std::cos(t), 12e-3 * std::sin(t), 0)).norm(), 1e-15);
  }
  const double xy[5][2] = {{0, 0}, {12, 0}, {0, 12}, {-12, 0}, {0, -12}};
  for (std::size_t i = 0; i < 5; ++i)
    EXPECT_LT((a.sensors[3 + i].position - 1e-3 * Eigen::Vector3d(xy[i][0], xy[i][1], 16)).norm(), 1e-15);
  for (const SensorPlacement& s : a.sensors) EXPECT_TRUE(s.orientation.isIdentity(0.0));
  EXPECT_EQ(a.index_of(5), 5);
  EXPECT_EQ(a.index_of(8), -1);
  EXPECT_EQ(a.index_of(-1), -1);
}

TEST(SensorArray, ShippedExampleIsThePaperLayout) {
  const SensorArray file = SensorArray::load(std::filesystem::path(MAGTRACK_SOURCE_DIR) / "examples/paper-3x5.json");
  const SensorArray code = SensorArray::paper_3_plus_5();
  EXPECT_EQ(file.name, code.name);
  ASSERT_EQ(file.size(), code.size());
  for (std::size_t i = 0; i < code.size(); ++i) {
    EXPECT_EQ(file.sensors[i].id, code.sensors[i].id);
    EXPECT_LT((file.sensors[i].position - code.sensors[i].position).norm(), 1e-12);
    EXPECT_TRUE(file.sensors[i].orientation.isApprox(code.sensors[i].orientation, 1e-12));
  }
}

TEST(SensorArray, RoundTripThroughJsonAndFile) {
  SensorArray a = SensorArray::paper_3_plus_5();
  a.name = "round \"trip\"";
  a.sensors[2].orientation = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  a.sensors[6].orientation = Eigen::AngleAxisd(std::acos(-1.0), Eigen::Vector3d::UnitX()).toRotationMatrix();
  a.sensors[4].id = 42;
  a.sensors[1].position = Eigen::Vector3d(1.234567890123e-3, -7.5e-3, 0.1e-3);

  const auto check = [&](const SensorArray& b) {
    EXPECT_EQ(b.name, a.name);
    ASSERT_EQ(b.size(), a.size());
    for (std::size_t i = 0; i < a.size(); ++i) {
      EXPECT_EQ(b.sensors[i].id, a.sensors[i].id);
      // mm <-> m costs at most a couple of ulps.
      EXPECT_LT((b.sensors[i].position - a.sensors[i].position).cwiseAbs().maxCoeff(), 1e-17) << i;
      EXPECT_LT((b.sensors[i].orientation - a.sensors[i].orientation).cwiseAbs().maxCoeff(), 1e-15) << i;
    }
  };
  check(SensorArray::from_json(a.to_json()));

  const auto path = temp_path("roundtrip.json");
  a.save(path);
  check(SensorArray::load(path));
  std::filesystem::remove(path);
}

TEST(SensorArray, EulerAnglesAndOptionalFields) {
  const SensorArray a = SensorArray::from_json(with_sensor3(
      R"({"id": 3, "position_mm": [5, 5, 16], "orientation_euler_deg": [90, 0, 0], "label": "B0"})"));
  Eigen::Matrix3d rz;
  rz << 0, -1, 0, 1, 0, 0, 0, 0, 1;
  EXPECT_LT((a.sensors[3].orientation - rz).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_TRUE(a.sensors[0].orientation.isIdentity(0.0));
  // ZYX order: Rz(a) Ry(b) Rx(c).
  const SensorArray b = SensorArray::from_json(
      with_sensor3(R"({"id": 3, "position_mm": [5, 5, 16], "orientation_euler_deg": [30, -20, 10]})"));
  const double k = std::acos(-1.0) / 180.0;
  const Eigen::Matrix3d expect = (Eigen::AngleAxisd(30 * k, Eigen::Vector3d::UnitZ()) *
                                  Eigen::AngleAxisd(-20 * k, Eigen::Vector3d::UnitY()) *
                                  Eigen::AngleAxisd(10 * k, Eigen::Vector3d::UnitX()))
                                     .toRotationMatrix();
  EXPECT_LT((b.sensors[3].orientation - expect).cwiseAbs().maxCoeff(), 1e-15);
  // A rotation typed to 9 digits is accepted and made exactly orthonormal.
  const SensorArray c = SensorArray::from_json(with_sensor3(
      R"({"id": 3, "position_mm": [5, 5, 16],
          "orientation": [[0.707106781, -0.707106781, 0], [0.707106781, 0.707106781, 0], [0, 0, 1]]})"));
  const Eigen::Matrix3d& r = c.sensors[3].orientation;
  EXPECT_LT((r.transpose() * r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff(), 1e-15);
}

// IsValid says what validate() throws, without throwing.
TEST(SensorArray, IsValidSaysWhatValidateThrows) {
  SensorArray a = SensorArray::paper_3_plus_5();
  EXPECT_TRUE(a.IsValid());
  std::string why;
  EXPECT_TRUE(a.IsValid(&why));
  a.sensors[2].id = a.sensors[1].id;
  EXPECT_FALSE(a.IsValid());
  ASSERT_FALSE(a.IsValid(&why));
  EXPECT_THAT(why, ::testing::HasSubstr("sensors[2].id"));
  try {
    a.validate();
    ADD_FAILURE() << "validate() accepted a duplicate id";
  } catch (const magtrack::Error& e) {
    EXPECT_EQ(why, e.what());
  }
}

TEST(SensorArray, BadPositionsNameTheField) {
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [1, 2]})")),
              HasSubstr("sensors[3].position_mm: expected 3 finite numbers"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [1, 2, 3, 4]})")),
              HasSubstr("sensors[3].position_mm: expected 3 finite numbers"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [1, "2", 3]})")),
              HasSubstr("sensors[3].position_mm: expected 3 finite numbers"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [1, 1e999, 3]})")),
              HasSubstr("sensors[3].position_mm[1]: expected a finite number"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [1, 2, -1e400]})")),
              HasSubstr("sensors[3].position_mm[2]: expected a finite number"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [1, null, 3]})")),
              HasSubstr("sensors[3].position_mm: expected 3 finite numbers"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3})")), HasSubstr("sensors[3].position_mm: missing"));
  // NaN is not JSON: the parser rejects it.
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [1, NaN, 3]})")),
              HasSubstr("sensors[3].position_mm[1]: JSON parse error"));
}

TEST(SensorArray, BadIdsNameTheField) {
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 1, "position_mm": [5, 5, 5]})")),
              HasSubstr("sensors[3].id: duplicate id 1 (also sensors[1])"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": -1, "position_mm": [5, 5, 5]})")),
              HasSubstr("sensors[3].id: expected 0..63"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 64, "position_mm": [5, 5, 5]})")),
              HasSubstr("sensors[3].id: expected 0..63"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 2.5, "position_mm": [5, 5, 5]})")),
              HasSubstr("sensors[3].id: expected an integer"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"position_mm": [5, 5, 5]})")), HasSubstr("sensors[3].id: missing"));
}

TEST(SensorArray, CoincidentSensorsNameTheField) {
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [10.05, 0, 0]})")),
              HasSubstr("sensors[3].position_mm: coincides with sensors[1]"));
  // 0.1 mm apart is allowed.
  EXPECT_NO_THROW(SensorArray::from_json(with_sensor3(R"({"id": 3, "position_mm": [10.1001, 0, 0]})")));
}

TEST(SensorArray, BadOrientationsNameTheField) {
  EXPECT_THAT(from_json_error(with_sensor3(
                  R"({"id": 3, "position_mm": [5, 5, 5], "orientation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]})")),
              HasSubstr("sensors[3].orientation: not a rotation"));
  EXPECT_THAT(from_json_error(with_sensor3(
                  R"({"id": 3, "position_mm": [5, 5, 5], "orientation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]})")),
              HasSubstr("sensors[3].orientation: not a rotation (determinant"));
  EXPECT_THAT(from_json_error(with_sensor3(
                  R"({"id": 3, "position_mm": [5, 5, 5], "orientation": [[1, 0, 0], [0, 1, 0]]})")),
              HasSubstr("sensors[3].orientation: expected 3 rows of 3"));
  EXPECT_THAT(from_json_error(with_sensor3(
                  R"({"id": 3, "position_mm": [5, 5, 5], "orientation": [[1, 0, 0], [0, 1], [0, 0, 1]]})")),
              HasSubstr("sensors[3].orientation[1]: expected 3 rows of 3"));
  EXPECT_THAT(from_json_error(with_sensor3(
                  R"({"id": 3, "position_mm": [5, 5, 5], "orientation": [[1, 0, 0], [0, 1, 0], [0, true, 1]]})")),
              HasSubstr("sensors[3].orientation[2][1]: expected a finite number"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [5, 5, 5], "orientation_euler_deg": [1, 2]})")),
              HasSubstr("sensors[3].orientation_euler_deg: expected 3 finite numbers"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position_mm": [5, 5, 5], "orientation_euler_deg": [0, 0, 0],
                                               "orientation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]})")),
              HasSubstr("sensors[3].orientation_euler_deg: give either"));
}

TEST(SensorArray, BadDocumentsNameTheField) {
  EXPECT_THAT(from_json_error(R"({"version": 1, "sensors": []})"), HasSubstr("format: missing"));
  EXPECT_THAT(from_json_error(R"({"format": "other", "version": 1, "sensors": []})"),
              HasSubstr("format: unknown format \"other\""));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "version": 2, "sensors": []})"),
              HasSubstr("version: unsupported version 2"));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "sensors": []})"), HasSubstr("version: missing"));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "version": 1, "units": "m", "sensors": []})"),
              HasSubstr("units: unsupported units \"m\""));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "version": 1})"), HasSubstr("sensors: missing"));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "version": 1, "sensors": {}})"),
              HasSubstr("sensors: expected an array"));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "version": 1, "name": 3, "sensors": []})"),
              HasSubstr("name: expected a string"));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "version": 1, "sensorz": []})"),
              HasSubstr("sensorz: unknown field"));
  EXPECT_THAT(from_json_error(with_sensor3(R"({"id": 3, "position": [5, 5, 5]})")),
              HasSubstr("sensors[3].position: unknown field"));
  EXPECT_THAT(from_json_error(with_sensor3("7")), HasSubstr("sensors[3]: expected an object"));
  EXPECT_THAT(from_json_error("[1, 2]"), HasSubstr("expected a JSON object"));
  EXPECT_THAT(from_json_error("{\"format\": "), HasSubstr("JSON parse error"));
  EXPECT_THAT(from_json_error(R"({"format": "magtrack-array", "version": 1, "sensors": [
                {"id": 0, "position_mm": [0, 0, 0]}, {"id": 1, "position_mm": [1, 0, 0]}]})"),
              HasSubstr("sensors: expected at least 3 sensors, got 2"));
}

TEST(SensorArray, ValidateInMemoryNamesTheField) {
  SensorArray a = SensorArray::paper_3_plus_5();
  a.sensors[5].position[1] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THAT(error_of([&] { a.validate(); }), HasSubstr("sensors[5].position: expected 3 finite numbers"));
  a = SensorArray::paper_3_plus_5();
  a.sensors[2].orientation(0, 1) = 0.1;
  EXPECT_THAT(error_of([&] { a.validate(); }), HasSubstr("sensors[2].orientation: not a rotation"));
  a = SensorArray::paper_3_plus_5();
  a.sensors[7].id = 3;
  EXPECT_THAT(error_of([&] { a.validate(); }), HasSubstr("sensors[7].id: duplicate id 3"));
  a = SensorArray::paper_3_plus_5();
  a.sensors.resize(2);
  EXPECT_THAT(error_of([&] { a.validate(); }), HasSubstr("sensors: expected at least 3"));
  EXPECT_THAT(error_of([&] { (void)a.to_json(); }), HasSubstr("sensors: expected at least 3"));
}

TEST(SensorArray, FileErrors) {
  const auto missing = temp_path("does_not_exist.json");
  std::filesystem::remove(missing);
  const std::string e = error_of([&] { SensorArray::load(missing); });
  EXPECT_THAT(e, HasSubstr(missing.string()));
  EXPECT_THAT(e, HasSubstr("no such file"));

  const auto bad = temp_path("bad.json");
  {
    std::ofstream(bad) << with_sensor3(R"({"id": 3, "position_mm": [1, 2]})");
  }
  const std::string e2 = error_of([&] { SensorArray::load(bad); });
  EXPECT_THAT(e2, HasSubstr(bad.string() + ": sensors[3].position_mm: expected 3 finite numbers"));
  std::filesystem::remove(bad);

  EXPECT_THAT(error_of([] { SensorArray::paper_3_plus_5().save("/nonexistent-dir/x/array.json"); }),
              HasSubstr("cannot write"));
}

}  // namespace
}  // namespace magtrack

namespace magtrack {
namespace {

TEST(SensorArrayGrid, BoardsOfEvenlySpacedSensors) {
  const SensorArray one = SensorArray::grid(4, 3, 15e-3);
  EXPECT_EQ(one.name, "grid-4x3");
  ASSERT_EQ(one.size(), 12u);
  EXPECT_TRUE(one.sensors[0].position.isApprox(Eigen::Vector3d(-22.5e-3, -15e-3, 0.0)));
  EXPECT_TRUE(one.sensors[11].position.isApprox(Eigen::Vector3d(22.5e-3, 15e-3, 0.0)));
  const SensorArray two = SensorArray::grid(4, 4, 15e-3, 1e-3, 2);
  EXPECT_EQ(two.name, "grid-4x4x2");
  ASSERT_EQ(two.size(), 32u);
  for (std::size_t k = 0; k < two.size(); ++k) EXPECT_EQ(two.sensors[k].id, static_cast<int>(k));
  EXPECT_DOUBLE_EQ(two.sensors[16].position.z(), 17e-3);  // the second board, 16 mm above the first
  EXPECT_TRUE(two.sensors[16].position.head<2>().isApprox(two.sensors[0].position.head<2>()));
  EXPECT_THROW(SensorArray::grid(0, 4, 15e-3), Error);
  EXPECT_THROW(SensorArray::grid(4, 4, 0.0), Error);
  EXPECT_THROW(SensorArray::grid(4, 4, 15e-3, 0.0, 3), Error);
  EXPECT_THROW(SensorArray::grid(1, 2, 15e-3), Error);  // 2 sensors: validate() wants 3
}

}  // namespace
}  // namespace magtrack
