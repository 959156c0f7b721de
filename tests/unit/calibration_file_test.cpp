// Calibration files: the EEPROM image (shared layout and CRC, every corruption the reader must name), the
// raw-count CSV, the JSON calibration file (exact round trip, every malformed field named), the geometry
// matching of options_for_array, and the temperature alert.
#include <magtrack/sim_device.hpp>
#include "magtrack/calibration_file.hpp"

#include <gtest/gtest.h>
#include <unistd.h>
#include <nlohmann/json.hpp>

#include <Eigen/Geometry>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <numbers>
#include <string>

#include "magtrack/cal_image.hpp"
#include "magtrack/error.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/version.hpp"
#include "expect_error.hpp"

namespace magtrack {
namespace {

using nlohmann::json;

// A synthetic calibration recording: the paper's array with random sensor errors, turned to n random
// attitudes in the default earth field.
CalibrationSet record(std::size_t n, std::uint64_t seed, const sim::SyntheticArray& array) {
  return sim::attitude_calibration_set(array, n, seed, 23.4);
}

sim::SyntheticArray device() { return sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), 5); }

using testing::expect_error;

// ---- EEPROM image -------------------------------------------------------------------------------------
TEST(CalImage, Crc16IsCcittFalse) {
  const char* check = "123456789";
  const auto* p = reinterpret_cast<const std::uint8_t*>(check);
  EXPECT_EQ(cal_image::crc16(p, 9), 0x29B1);  // the catalogued check value of CRC-16/CCITT-FALSE
  EXPECT_EQ(cal_image::crc16(p + 4, 5, cal_image::crc16(p, 4)), 0x29B1) << "continuation";
  constexpr std::uint8_t kCheck[9] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  static_assert(cal_image::crc16(kCheck, 9) == 0x29B1, "usable at compile time, as the firmware does");
}

TEST(CalImage, RoundTripThroughTheImage) {
  CalibrationSet set = record(50, 1, device());
  set.ids = {0, 1, 2, 3, 4, 5, 6, 7};
  set.temperature_c = -3.5;
  const std::vector<std::uint8_t> image = make_calibration_image(set, 10);
  ASSERT_EQ(image.size(), 16u + 50u * 48u);
  EXPECT_EQ(std::memcmp(image.data(), "MTCL", 4), 0);
  EXPECT_EQ(image[4], 2);
  CalibrationImageInfo info;
  const CalibrationSet back = read_calibration_image(image, &info);
  EXPECT_EQ(back.num_sensors, 8u);
  EXPECT_EQ(back.counts, set.counts);
  EXPECT_EQ(back.ids, set.ids);
  EXPECT_DOUBLE_EQ(back.lsb_per_ut, 6.6);
  EXPECT_DOUBLE_EQ(back.full_scale_ut, 500.0);
  EXPECT_DOUBLE_EQ(back.temperature_c, -3.5);
  EXPECT_EQ(info.rate_hz, 10u);
  EXPECT_EQ(info.sensor_map, 0xFFu);
  EXPECT_EQ(info.image_bytes, image.size());

  // A read-out of the whole EEPROM (trailing bytes) is accepted; the records end where count says.
  std::vector<std::uint8_t> whole = image;
  whole.resize(128 * 1024, 0xFF);
  EXPECT_EQ(read_calibration_image(whole).counts, set.counts);
}

TEST(CalImage, IdsComeFromTheSensorMapAndTheRangeFromItsCode) {
  CalibrationSet set(3);
  set.ids = {1, 4, 6};
  set.lsb_per_ut = 13.2;
  set.full_scale_ut = 200.0;
  const std::int16_t r[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
  set.add(r);
  const std::vector<std::uint8_t> image = make_calibration_image(set);
  EXPECT_EQ(image[6], 0x52);  // bits 1, 4, 6
  EXPECT_EQ(image[7], 1);     // +-200 uT
  const CalibrationSet back = read_calibration_image(image);
  EXPECT_EQ(back.ids, (std::vector<int>{1, 4, 6}));
  EXPECT_DOUBLE_EQ(back.lsb_per_ut, 13.2);
  EXPECT_DOUBLE_EQ(back.full_scale_ut, 200.0);
  EXPECT_TRUE(std::isnan(back.temperature_c));
}

// Rewrites a header field and recomputes the CRC, so that only the field itself is wrong.
std::vector<std::uint8_t> with_header(std::vector<std::uint8_t> image, std::size_t offset, std::uint8_t value) {
  image[offset] = value;
  cal_image::Header h;
  (void)cal_image::decode_header(image.data(), image.size(), h);
  const std::size_t records = image.size() - 16;
  cal_image::put_u16(image.data() + 14, cal_image::image_crc(h, cal_image::crc16(image.data() + 16, records)));
  return image;
}

TEST(CalImage, EveryCorruptionIsNamed) {
  CalibrationSet set = record(20, 2, device());
  const std::vector<std::uint8_t> good = make_calibration_image(set);
  const auto read = [](std::vector<std::uint8_t> b) { return [b] { (void)read_calibration_image(b); }; };

  expect_error(read({}), "truncated: 0 bytes");
  expect_error(read(std::vector<std::uint8_t>(good.begin(), good.begin() + 10)), "truncated: 10 bytes");
  std::vector<std::uint8_t> magic = good;
  magic[0] = 'X';
  expect_error(read(magic), "bad magic");
  std::vector<std::uint8_t> blank(good.size(), 0);  // an unfinished recording: the magic is zeroed
  expect_error(read(blank), "bad magic");
  expect_error(read(with_header(good, 4, 1)), "unknown version 1");
  expect_error(read(with_header(good, 4, 9)), "unknown version 9");
  expect_error(read(with_header(good, 5, 0)), "k = 0 sensors, out of range");
  expect_error(read(with_header(good, 5, 9)), "k = 9 sensors, out of range");
  expect_error(read(with_header(good, 6, 0x7F)), "sensor map 0x7F has 7 sensors, but k = 8");
  expect_error(read(with_header(good, 7, 2)), "unknown range code 2");
  std::vector<std::uint8_t> many = good;
  cal_image::put_u16(many.data() + 10, 2001);
  expect_error(read(many), "count = 2001 records, more than the 2000");
  std::vector<std::uint8_t> beyond = good;
  cal_image::put_u16(beyond.data() + 10, 21);
  expect_error(read(beyond), "count = 21 records of 8 sensors need 1024 bytes, the image has 976");
  expect_error(read(std::vector<std::uint8_t>(good.begin(), good.end() - 1)), "truncated, or count beyond the image");
  // Any single flipped bit in the records or the header fields is a CRC error (or a field error).
  for (std::size_t byte = 4; byte < good.size(); byte += 7) {
    std::vector<std::uint8_t> bad = good;
    bad[byte] ^= 0x04;
    EXPECT_THROW((void)read_calibration_image(bad), Error) << byte;
  }
  std::vector<std::uint8_t> flipped = good;
  flipped[500] ^= 0x01;
  expect_error(read(flipped), "bad CRC");
  std::vector<std::uint8_t> crc = good;
  crc[14] ^= 0xFF;
  expect_error(read(crc), "bad CRC: stored");
}

TEST(CalImage, MakeRefusesWhatAnImageCannotHold) {
  CalibrationSet set = record(20, 2, device());
  set.lsb_per_ut = 7.0;
  expect_error([&] { (void)make_calibration_image(set); }, "neither range");
  set.lsb_per_ut = 6.6;
  set.ids = {0, 1, 2, 3, 4, 5, 6, 8};
  expect_error([&] { (void)make_calibration_image(set); }, "bus numbers 0..7");
  CalibrationSet nine(9);
  expect_error([&] { (void)make_calibration_image(nine); }, "9 sensors");
}

// ---- CSV ------------------------------------------------------------------------------------------------
TEST(CalibrationCsv, RoundTripAndFormat) {
  CalibrationSet set = record(30, 3, device());
  set.ids = {0, 1, 2, 3, 4, 5, 6, 9};
  const std::string csv = to_calibration_csv(set);
  ASSERT_EQ(csv.substr(0, csv.find('\n')), "# temperature_c: 23.4");  // the set's temperature travels along
  const std::string body = csv.substr(csv.find('\n') + 1);
  EXPECT_EQ(body.substr(0, body.find('\n')),
            "s0x,s0y,s0z,s1x,s1y,s1z,s2x,s2y,s2z,s3x,s3y,s3z,s4x,s4y,s4z,s5x,s5y,s5z,s6x,s6y,s6z,s9x,s9y,s9z");
  EXPECT_DOUBLE_EQ(read_calibration_csv(csv).temperature_c, 23.4);
  const CalibrationSet back = read_calibration_csv(csv, 13.2, 200.0, 21.0);
  EXPECT_EQ(back.num_sensors, 8u);
  EXPECT_EQ(back.ids, set.ids);
  EXPECT_EQ(back.counts, set.counts);
  EXPECT_DOUBLE_EQ(back.lsb_per_ut, 13.2);
  EXPECT_DOUBLE_EQ(back.full_scale_ut, 200.0);
  EXPECT_DOUBLE_EQ(back.temperature_c, 21.0);

  const CalibrationSet crlf = read_calibration_csv("# comment\r\ns2x, s2y ,s2z\r\n\r\n1,-2,+3\r\n# more\r\n4,5,6\r\n");
  EXPECT_EQ(crlf.ids, (std::vector<int>{2}));
  EXPECT_EQ(crlf.counts, (std::vector<std::int16_t>{1, -2, 3, 4, 5, 6}));
}

TEST(CalibrationCsv, BadFilesAreNamed) {
  const auto read = [](std::string text) { return [text] { (void)read_calibration_csv(text); }; };
  expect_error(read(""), "no header line");
  expect_error(read("s0x,s0y,s0z\n"), "no readings after the header");
  expect_error(read("s0x,s0y\n1,2\n"), "line 1: 2 columns in the header, expected 3 per sensor");
  expect_error(read("s0x,s0y,s0q\n1,2,3\n"), "line 1: column 3 is 's0q', expected s<id>z");
  expect_error(read("s0x,s1y,s0z\n1,2,3\n"), "column 2 is 's1y', expected s<id>y with the id of column 1");
  expect_error(read("1,2,3\n4,5,6\n"), "line 1: column 1 is '1', expected s<id>x");
  expect_error(read("s0x,s0y,s0z,s0x,s0y,s0z\n"), "sensor id 0 appears twice");
  expect_error(read("s0x,s0y,s0z,s1x,s1y,s1z\n1,2,3,4,5,6\n1,2,3,4,5\n"),
               "line 3: 5 values, expected 6 (2 sensors x 3 axes: s0x..s1z)");
  expect_error(read("s0x,s0y,s0z\n1,2,3\n1,x,3\n"), "line 3, column 2 (s0y): 'x' is not an integer count");
  expect_error(read("s0x,s0y,s0z\n1,2.5,3\n"), "line 2, column 2 (s0y): '2.5' is not an integer count");
  expect_error(read("s0x,s0y,s0z\n1,,3\n"), "line 2, column 2 (s0y): '' is not an integer count");
  expect_error(read("s0x,s0y,s0z\n1,2,9000\n"), "9000 is outside the 14-bit count range");
  expect_error(read("# temperature_c: warm\ns0x,s0y,s0z\n1,2,3\n"), "line 1: 'warm' is no temperature");
  expect_error(read("# temperature_c: 500\ns0x,s0y,s0z\n1,2,3\n"), "line 1: '500' is no temperature");
  expect_error(read("# temperature_c: 15\n# temperature_c: 35\ns0x,s0y,s0z\n1,2,3\n"),
               "line 2: a second temperature_c (35 C after 15 C)");
  // Any other comment is a comment; the caller's temperature wins over the file's.
  EXPECT_DOUBLE_EQ(read_calibration_csv("# temperature: 35\n# temperature_c: +35.5\ns0x,s0y,s0z\n1,2,3\n").temperature_c, 35.5);
  EXPECT_DOUBLE_EQ(read_calibration_csv("# temperature_c: 35\ns0x,s0y,s0z\n1,2,3\n", 6.6, 500.0, 20.0).temperature_c, 20.0);
}

// ---- Calibration file -------------------------------------------------------------------------------------
class CalibrationFileTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const sim::SyntheticArray array = device();
    CalibrationSet set = record(600, 4, array);
    set.ids = {0, 1, 2, 3, 4, 5, 6, 7};
    CalibrationOptions o = options_for_array(array.geometry, set);
    o.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
    cal_ = new Calibration(calibrate(set, o));
    cal_->device_serial = "0042003A3138510B33353533";
    cal_->date = "2026-12-13T06:30:00Z";
  }
  static void TearDownTestSuite() { delete cal_; }
  static Calibration* cal_;
};
Calibration* CalibrationFileTest::cal_ = nullptr;

TEST_F(CalibrationFileTest, JsonRoundTripIsExact) {
  const Calibration& a = *cal_;
  ASSERT_TRUE(a.accepted) << a.summary;
  EXPECT_EQ(a.library_version, library_version());
  const Calibration b = calibration_from_json(calibration_to_json(a));
  ASSERT_EQ(b.size(), a.size());
  EXPECT_EQ(b.ids, a.ids);
  EXPECT_EQ(b.reference_orientation, a.reference_orientation);
  EXPECT_EQ(b.field_magnitude_ut, a.field_magnitude_ut);
  EXPECT_EQ(b.field_magnitude_given, a.field_magnitude_given);
  EXPECT_EQ(b.lsb_per_ut, a.lsb_per_ut);
  EXPECT_EQ(b.full_scale_ut, a.full_scale_ut);
  EXPECT_EQ(b.temperature_c, a.temperature_c);
  EXPECT_EQ(b.readings, a.readings);
  EXPECT_EQ(b.device_serial, a.device_serial);
  EXPECT_EQ(b.date, a.date);
  EXPECT_EQ(b.library_version, a.library_version);
  EXPECT_EQ(b.accepted, a.accepted);
  EXPECT_EQ(b.reasons, a.reasons);
  EXPECT_EQ(b.summary, a.summary);
  for (std::size_t k = 0; k < a.size(); ++k) {
    const SensorCalibration& x = a.sensors[k];
    const SensorCalibration& y = b.sensors[k];
    EXPECT_EQ(y.offset, x.offset) << k;
    EXPECT_EQ(y.T, x.T) << k;
    EXPECT_EQ(y.R, x.R) << k;
    EXPECT_EQ(y.gain, x.gain) << k;
    EXPECT_EQ(y.non_orthogonality_deg, x.non_orthogonality_deg) << k;
    EXPECT_EQ(y.offset_ut, x.offset_ut) << k;
    EXPECT_EQ(y.euler_deg, x.euler_deg) << k;
    EXPECT_EQ(y.mounting_deg, x.mounting_deg) << k;
    EXPECT_EQ(y.samples, x.samples) << k;
    EXPECT_EQ(y.saturated, x.saturated) << k;
    EXPECT_EQ(y.residual_rms_ut, x.residual_rms_ut) << k;
    EXPECT_EQ(y.alignment_rms_ut, x.alignment_rms_ut) << k;
    EXPECT_EQ(y.coverage, x.coverage) << k;
    EXPECT_EQ(y.condition, x.condition) << k;
    EXPECT_EQ(y.consistency, x.consistency) << k;
    EXPECT_EQ(y.consistency_alert, x.consistency_alert) << k;
    EXPECT_EQ(y.iterations, x.iterations) << k;
    EXPECT_EQ(y.accepted, x.accepted) << k;
    EXPECT_EQ(y.reasons, x.reasons) << k;
    EXPECT_EQ(y.sigma_offset_ut, x.sigma_offset_ut) << k;
    EXPECT_EQ(y.sigma_gain, x.sigma_gain) << k;
    EXPECT_EQ(y.sigma_non_orthogonality_deg, x.sigma_non_orthogonality_deg) << k;
    EXPECT_EQ(y.sigma_rotation_deg, x.sigma_rotation_deg) << k;
    EXPECT_TRUE(x.sigma_offset_ut.allFinite() && x.sigma_rotation_deg.allFinite()) << k;
  }
  EXPECT_EQ(b.guidance, a.guidance);
  EXPECT_EQ(b.temperature_min_c, a.temperature_min_c);
  EXPECT_EQ(b.temperature_max_c, a.temperature_max_c);
  EXPECT_FALSE(b.temperature_compensated);
  // ... and so the loaded calibration converts readings exactly as the computed one.
  const CalibrationSet more = record(5, 99, device());
  FieldFrame fa, fb;
  for (std::size_t n = 0; n < more.readings(); ++n) {
    const std::span<const std::int16_t> row(more.counts.data() + 24 * n, 24);
    a.apply(row, fa);
    b.apply(row, fb);
    EXPECT_EQ(fa.field, fb.field);
  }
}

TEST_F(CalibrationFileTest, SaveAndLoad) {
  const std::filesystem::path path =
      std::filesystem::temp_directory_path() / ("magtrack_calfile_" + std::to_string(getpid()) + ".json");
  save_calibration(*cal_, path);
  const Calibration b = load_calibration(path);
  EXPECT_EQ(b.sensors[5].T, cal_->sensors[5].T);
  const json j = json::parse(calibration_to_json(*cal_));
  EXPECT_EQ(j["format"], "magtrack-calibration");
  EXPECT_EQ(j["version"], 2);
  EXPECT_EQ(j["sensors"][3]["derived"]["sigma_gain"].size(), 3u);
  EXPECT_EQ(j["temperature_range_c"], json::array({23.4, 23.4}));
  EXPECT_EQ(j["parameters"], 93);
  EXPECT_EQ(j["readings"], 600);
  std::filesystem::remove(path);
  expect_error([&] { (void)load_calibration(path); }, "cannot open");
}

TEST_F(CalibrationFileTest, BadFieldsAreNamed) {
  const json good = json::parse(calibration_to_json(*cal_));
  const auto load = [](const json& j) { return [s = j.dump()] { (void)calibration_from_json(s); }; };
  const auto edit = [&](const std::function<void(json&)>& f) {
    json j = good;
    f(j);
    return j;
  };
  expect_error([] { (void)calibration_from_json("{\"format\": "); }, "not valid JSON");
  expect_error([] { (void)calibration_from_json("[1, 2]"); }, "(top level): expected an object");
  expect_error(load(edit([](json& j) { j["format"] = "other"; })), "format: expected \"magtrack-calibration\"");
  expect_error(load(edit([](json& j) { j["version"] = 3; })), "version: 3 is not a version this library reads (1 to 2)");
  expect_error(load(edit([](json& j) { j["sensors"][2]["derived"]["sigma_gain"][0] = -1e-4; })),
               "sensors[2].derived.sigma_gain: a standard error is never negative");
  expect_error(load(edit([](json& j) { j["sensors"][2]["derived"].erase("sigma_rotation_deg"); })),
               "sensors[2].derived.sigma_rotation_deg: missing");
  expect_error(load(edit([](json& j) { j["sensors"][2]["temperature"]["gain_drift_per_c"][0] = 2.3e-4; })),
               "sensors[2].temperature: drift coefficients, but temperature_compensated is false");
  expect_error(load(edit([](json& j) { j["sensors"][2]["temperature"]["gain_drift_per_c"][0] = 0.5; })),
               "sensors[2].temperature.gain_drift_per_c: beyond +-0.1 %/C");
  expect_error(load(edit([](json& j) { j["temperature_range_c"] = json::array({30.0, 20.0}); })),
               "temperature_range_c: expected [lowest, highest] degC, or null");
  expect_error(load(edit([](json& j) { j["temperature_range_c"] = json::array({10.0, 20.0}); })),
               "temperature_c: not within temperature_range_c");
  expect_error(load(edit([](json& j) { j["version"] = 1; })), "guidance: unknown field");
  expect_error(load(edit([](json& j) { j.erase("range"); })), "range: missing");
  expect_error(load(edit([](json& j) { j["range"]["lsb_per_ut"] = -6.6; })), "range.lsb_per_ut: -6.6 is not positive");
  expect_error(load(edit([](json& j) { j["field_magnitude_ut"] = "46"; })), "field_magnitude_ut: expected a number");
  expect_error(load(edit([](json& j) { j["temperature_c"] = "warm"; })), "temperature_c: expected a number or null");
  expect_error(load(edit([](json& j) { j["sensors"] = json::array(); })), "sensors: expected an array of 1 to 64");
  expect_error(load(edit([](json& j) { j["sensors"][3]["T_tesla_per_count"][0][2] = 1e-9; })),
               "sensors[3].T_tesla_per_count: not lower triangular");
  expect_error(load(edit([](json& j) { j["sensors"][2]["T_tesla_per_count"][1][1] = -1e-7; })),
               "sensors[2].T_tesla_per_count: the diagonal must be positive");
  expect_error(load(edit([](json& j) { j["sensors"][1]["T_tesla_per_count"][1] = json::array({1, 2}); })),
               "sensors[1].T_tesla_per_count: expected 3 rows of 3 numbers");
  expect_error(load(edit([](json& j) { j["sensors"][4]["offset_counts"] = json::array({1, 2}); })),
               "sensors[4].offset_counts: expected 3 numbers");
  expect_error(load(edit([](json& j) { j["sensors"][5]["R"][0][0] = 2.0; })), "sensors[5].R: not a rotation matrix");
  expect_error(load(edit([](json& j) {
                 j["sensors"][0]["R"] = json::array({json::array({0, -1, 0}), json::array({1, 0, 0}), json::array({0, 0, 1})});
               })),
               "sensors[0].R: the reference sensor's rotation must be the identity");
  expect_error(load(edit([](json& j) { j["sensors"][6]["id"] = 3; })), "sensors[6].id: 3 is used by an earlier sensor");
  expect_error(load(edit([](json& j) { j["sensors"][6]["id"] = 64; })), "sensors[6].id: 64 is no sensor slot");
  expect_error(load(edit([](json& j) { j["sensors"][7]["quality"].erase("coverage"); })),
               "sensors[7].quality.coverage: missing");
  expect_error(load(edit([](json& j) { j["sensors"][7]["quality"]["samples"] = -1; })),
               "sensors[7].quality.samples: expected a non-negative integer");
  expect_error(load(edit([](json& j) { j["sensors"][7]["derived"]["gain"][1] = nullptr; })),
               "sensors[7].derived.gain: expected 3 finite numbers");
  expect_error(load(edit([](json& j) { j["sensors"][7]["reasons"] = json::array({1}); })),
               "sensors[7].reasons[0]: expected a string");
  expect_error(load(edit([](json& j) { j["sensors"][2]["accepted"] = false; })),
               "accepted: true, but a sensor is not accepted");
  expect_error(load(edit([](json& j) { j["reference_orientation"][2][2] = -1.0; })),
               "reference_orientation: not a rotation matrix");
}

// ---- Geometry -----------------------------------------------------------------------------------------------
TEST(CalibrationGeometry, OptionsFollowTheArrayIdsAndCalibrationKeepsThem) {
  SensorArray array = SensorArray::paper_3_plus_5();
  for (std::size_t i = 0; i < array.size(); ++i) array.sensors[i].id = static_cast<int>(10 + i);
  array.sensors[3].orientation = Eigen::AngleAxisd(std::numbers::pi, Eigen::Vector3d::UnitX()).toRotationMatrix();
  CalibrationSet set(2);
  set.ids = {13, 10};
  const CalibrationOptions o = options_for_array(array, set);
  ASSERT_EQ(o.nominal_orientations.size(), 2u);
  EXPECT_EQ(o.nominal_orientations[0], array.sensors[3].orientation);
  EXPECT_EQ(o.nominal_orientations[1], array.sensors[0].orientation);
  set.ids = {13, 5};
  expect_error([&] { (void)options_for_array(array, set); }, "has no sensor with id 5 (column 1 of the recording)");
  set.ids.clear();
  expect_error([&] { (void)options_for_array(array, set); }, "has 8 sensors, the recording 2");

  // Without ids in the set, the columns are the array's sensors in order and take the array's ids.
  CalibrationSet plain = record(300, 8, device());
  const CalibrationOptions po = options_for_array(array, plain);
  EXPECT_EQ(po.sensor_ids, (std::vector<int>{10, 11, 12, 13, 14, 15, 16, 17}));
  const Calibration pc = calibrate(plain, po);
  EXPECT_EQ(pc.ids, po.sensor_ids);
  EXPECT_EQ(pc.reference_orientation, array.sensors[0].orientation);
  CalibrationOptions clash = po;
  plain.ids = {0, 1, 2, 3, 4, 5, 6, 7};
  expect_error([&] { (void)calibrate(plain, clash); }, "sensor_ids differ from the calibration set's ids");

  CalibrationSet full = record(300, 6, device());
  full.ids = {20, 21, 22, 23, 24, 25, 26, 27};
  EXPECT_EQ(calibrate(full).ids, full.ids);
  full.ids[3] = 20;
  expect_error([&] { (void)calibrate(full); }, "ids[0] and ids[3] are both 20");
  full.ids = {1, 2};
  expect_error([&] { (void)calibrate(full); }, "2 ids for 8 sensors");
}

// ---- Temperature ----------------------------------------------------------------------------------------------
TEST(TemperatureCheck, AlertsBeyondTheThresholdOnly) {
  Calibration cal;
  cal.temperature_c = 25.0;
  EXPECT_EQ(check_temperature(cal, 25.0).verdict, TemperatureCheck::Verdict::kOk);
  EXPECT_EQ(check_temperature(cal, 30.0).verdict, TemperatureCheck::Verdict::kOk) << "5 C is not more than 5 C";
  EXPECT_EQ(check_temperature(cal, 19.9).verdict, TemperatureCheck::Verdict::kRecalibrate);
  const TemperatureCheck hot = check_temperature(cal, 31.5);
  EXPECT_TRUE(hot.recalibrate());
  EXPECT_DOUBLE_EQ(hot.difference_c, 6.5);
  EXPECT_EQ(hot.message(), "temperature 31.5 C is 6.5 C above the calibration's 25.0 C (more than 5.0 C): recalibrate");
  EXPECT_EQ(check_temperature(cal, 31.5, 10.0).verdict, TemperatureCheck::Verdict::kOk);
  EXPECT_EQ(check_temperature(cal, 27.0, 1.0).verdict, TemperatureCheck::Verdict::kRecalibrate);
  EXPECT_EQ(check_temperature(cal, 24.0).message(), "temperature 24.0 C is 1.0 C below the calibration's 25.0 C (within 5.0 C)");
  EXPECT_STREQ(to_string(TemperatureCheck::Verdict::kRecalibrate), "recalibrate");
}

// A version-1 file (before the precision and temperature fields) still loads: no sigmas, no drift.
TEST_F(CalibrationFileTest, Version1FilesStillLoad) {
  json j = json::parse(calibration_to_json(*cal_));
  j["version"] = 1;
  for (const char* key : {"temperature_range_c", "temperature_compensated", "guidance"}) j.erase(key);
  for (auto& s : j["sensors"]) {
    s.erase("temperature");
    for (const char* key : {"sigma_offset_ut", "sigma_gain", "sigma_non_orthogonality_deg", "sigma_rotation_deg"})
      s["derived"].erase(key);
  }
  const Calibration old = calibration_from_json(j.dump());
  EXPECT_EQ(old.sensors[4].T, cal_->sensors[4].T);
  EXPECT_TRUE(std::isnan(old.sensors[4].sigma_gain(0)));
  EXPECT_FALSE(old.temperature_compensated);
  EXPECT_EQ(old.temperature_min_c, cal_->temperature_c);
  EXPECT_EQ(old.temperature_max_c, cal_->temperature_c);
  EXPECT_TRUE(check_temperature(old, cal_->temperature_c + 6.0).recalibrate());
  // A version-2 field in a version-1 file is refused (it would be ignored).
  j["sensors"][0]["derived"]["sigma_gain"] = json::array({1e-4, 1e-4, 1e-4});
  expect_error([&] { (void)calibration_from_json(j.dump()); }, "sensors[0].derived.sigma_gain: unknown field");
}

TEST(TemperatureCheck, AlertsOutsideTheCalibratedRangeOnly) {
  Calibration cal;
  cal.temperature_c = 25.0;
  cal.temperature_min_c = 15.0;
  cal.temperature_max_c = 35.0;
  cal.temperature_compensated = true;
  EXPECT_EQ(check_temperature(cal, 16.0).verdict, TemperatureCheck::Verdict::kOk);
  EXPECT_EQ(check_temperature(cal, 16.0).message(), "temperature 16.0 C is within the calibrated range 15.0 to 35.0 C");
  EXPECT_EQ(check_temperature(cal, 40.0).verdict, TemperatureCheck::Verdict::kOk) << "5 C beyond is not more than 5 C";
  EXPECT_EQ(check_temperature(cal, 9.0).verdict, TemperatureCheck::Verdict::kRecalibrate);
  const TemperatureCheck hot = check_temperature(cal, 45.0);
  EXPECT_DOUBLE_EQ(hot.difference_c, 10.0);
  EXPECT_EQ(hot.message(),
            "temperature 45.0 C is 10.0 C above the calibrated range 15.0 to 35.0 C (more than 5.0 C): recalibrate");
}

TEST(TemperatureCheck, UnknownTemperatureNeverAlerts) {
  Calibration cal;  // temperature unknown (NaN)
  const TemperatureCheck a = check_temperature(cal, 80.0);
  EXPECT_EQ(a.verdict, TemperatureCheck::Verdict::kUnknown);
  EXPECT_FALSE(a.recalibrate());
  EXPECT_NE(a.message().find("the calibration's temperature is unknown"), std::string::npos) << a.message();
  cal.temperature_c = 25.0;
  const TemperatureCheck b = check_temperature(cal, std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(b.verdict, TemperatureCheck::Verdict::kUnknown);
  EXPECT_NE(b.message().find("temperature unknown (the calibration was taken at 25.0 C)"), std::string::npos);
  EXPECT_EQ(check_temperature(cal, 50.0, 0.0).verdict, TemperatureCheck::Verdict::kUnknown);
  EXPECT_NE(check_temperature(cal, 50.0, -1.0).message().find("no positive number"), std::string::npos);
  // The temperature travels from the image into the calibration.
  CalibrationSet set = record(300, 7, device());
  set.temperature_c = 18.0;
  const CalibrationSet from_image = read_calibration_image(make_calibration_image(set));
  const Calibration c = calibrate(from_image);
  EXPECT_DOUBLE_EQ(c.temperature_c, 18.0);
  EXPECT_TRUE(check_temperature(c, 24.0).recalibrate());
  EXPECT_FALSE(check_temperature(c, 22.0).recalibrate());
}

}  // namespace
}  // namespace magtrack
