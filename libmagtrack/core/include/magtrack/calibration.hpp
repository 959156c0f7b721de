// Sensor-array calibration (paper Section 5, Equations 1 to 4): raw counts -> field vectors in one frame.
//
// Input: a CalibrationSet, N readings of K sensors taken while the array is turned freely in a homogeneous
// field. Output: a Calibration holding, per sensor k, the offset O_k (counts), the lower-triangular T_k
// (tesla per count) and the rotation R_k onto the reference sensor 0 (R_0 = I), so that
//     B_k = F R_k T_k (V_k - O_k)                                        (paper Eqs. 2 and 3)
// is the field at sensor k in the common frame (F = Calibration::reference_orientation, identity by
// default: the common frame is sensor 0's own axes).
//
// Stage 1 (Eq. 1), each sensor alone: closed-form algebraic ellipsoid fit (least squares on the quadric,
// O and T from the Cholesky factor of its matrix), refined with Ceres (Levenberg-Marquardt) on
//     kAlgebraic:  r_n = (B0^2 - |T (V_n - O)|^2) / (2 B0)      (Eq. 1, scaled to field units)
//     kGeometric:  r_n = B0 - |T (V_n - O)|
// with an optional robust loss rho(r^2). B0 is given (CalibrationOptions::field_magnitude) or arbitrary.
// Stage 2 (Eq. 3), each k >= 1: closed-form Wahba/Kabsch rotation (SVD of sum_n b0_n b_k,n^T, no centring,
// determinant-corrected), refined with Ceres on the quaternion manifold, r_n = b0_n - R_k b_k,n.
// Consistency (Eq. 4): E_k = 1/(N-1) sum_n |B_k,n - median_k' B_k',n|^2 on any homogeneous-field recording.
//
// Temperature (paper Section 3): check_temperature() compares a reading's temperature with the
// calibration's and says when to recalibrate. Files: magtrack/calibration_file.hpp.
//
// docs/calibration.md gives the objective, the units and the quality figures.
#pragma once

#include "magtrack/export.hpp"

#include <Eigen/Core>

#include <cstddef>
#include <cstdint>
#include <functional>
#include <limits>
#include <span>
#include <string>
#include <vector>

#include "magtrack/types.hpp"  // RobustLoss
#include "magtrack/field_frame.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/raw_frame.hpp"

namespace magtrack {

// ---------------------------------------------------------------------------------------------------
// The recording a calibration is computed from.
struct MAGTRACK_EXPORT CalibrationSet {
  std::size_t num_sensors = 0;          // K
  // Row-major, reading n occupies counts[3K n .. 3K n + 3K): x0 y0 z0 x1 y1 z1 ... (RawFrame layout).
  std::vector<std::int16_t> counts;
  // Optional, empty or K per reading: bit i set when axis i of that sensor saturated in that reading.
  // Independently of it, a count at or beyond full_scale_ut * lsb_per_ut (or at the 14-bit limits)
  // counts as saturated.
  std::vector<std::uint8_t> saturated;
  double lsb_per_ut = 6.6;             // nominal sensitivity of the range the set was taken at (LSB/uT)
  double full_scale_ut = 500.0;        // that range's full scale, uT
  double temperature_c = std::numeric_limits<double>::quiet_NaN();  // degC when taken (NaN: unknown)
  // Optional, empty or K: the physical slot (sensor id, 0..63) of each column, e.g. the bus numbers of
  // an EEPROM image's sensor map. Empty: 0..K-1. calibrate() copies it to Calibration::ids.
  std::vector<int> ids;

  CalibrationSet() = default;
  explicit CalibrationSet(std::size_t k) : num_sensors(k) {}

  std::size_t readings() const { return num_sensors == 0 ? 0 : counts.size() / (3 * num_sensors); }
  // Appends one reading (3K counts; saturation flags: empty or K). Throws magtrack::Error on a size mismatch.
  void add(std::span<const std::int16_t> reading, std::span<const std::uint8_t> saturation = {});
  std::int16_t count(std::size_t reading, std::size_t sensor, std::size_t axis) const {
    return counts[3 * num_sensors * reading + 3 * sensor + axis];
  }
  // True when that sensor's reading is saturated (flag or count at the limit).
  bool is_saturated(std::size_t reading, std::size_t sensor) const;
};

enum class CalibrationResidual : std::uint8_t {
  kAlgebraic,  // Eq. 1: (B0^2 - |b|^2) / (2 B0); weights large-|b| samples a little more
  kGeometric   // B0 - |b|: the distance to the sphere
};

// Where calibrate() is: `done` of `total` refinement steps (2K - 1 for K sensors); stage 1 or 2.
struct CalibrationProgress {
  std::size_t done = 0;
  std::size_t total = 0;
  int stage = 1;
};

struct MAGTRACK_EXPORT CalibrationOptions {
  // Ambient field modulus B0, uT. NaN: arbitrary scale; B0 is then set to the mean field the sensors
  // report at their nominal sensitivity (after the offsets are removed), and the result says so.
  double field_magnitude_ut = std::numeric_limits<double>::quiet_NaN();
  CalibrationResidual residual = CalibrationResidual::kAlgebraic;
  RobustLoss loss = RobustLoss::kNone;  // applied to each reading's residual in both stages
  double loss_scale_ut = 0.5;           // robust loss scale, uT (> 0)
  int max_iterations = 50;              // Ceres iterations per problem (>= 1)
  bool refine_alignment = true;         // Stage 2: refine the closed-form rotation with Ceres

  // Quality gates (a sensor failing one is rejected with a plain-words reason).
  std::size_t min_samples = 100;        // unsaturated readings per sensor (>= 10)
  int coverage_bands = 10;              // equal-area sphere cells: bands in z x (2 bands) in azimuth
  double min_coverage = 0.5;            // fraction of those cells visited by the corrected directions
  double max_residual_ut = 2.0;         // Stage-1 residual RMS, uT
  double max_alignment_residual_ut = 3.0;  // Stage-2 RMS of |b0 - R b_k|, uT
  double max_condition = 1e4;           // condition number of the column-scaled Stage-1 Jacobian
  double max_offset_ut = 50.0;          // |offset| sanity bound, uT (nominal sensitivity)
  double max_gain_deviation = 0.2;      // |gain - 1| sanity bound (relative to the nominal sensitivity)
  double max_non_orthogonality_deg = 5.0;
  // Optional, empty or K: each sensor's nominal orientation (sensor axes -> array frame, as in
  // SensorArray). When given, R_k must lie within max_mounting_deg of the nominal R0^T Rk (a sensor
  // fitted the wrong way round is rejected), and Calibration::reference_orientation is set to the
  // nominal orientation of sensor 0, so apply() gives fields in the array frame.
  std::vector<Eigen::Matrix3d> nominal_orientations;
  // Optional, empty or K: the sensor ids (slots) of the columns, as in the SensorArray; they become
  // Calibration::ids. Must agree with CalibrationSet::ids when both are given. options_for_array()
  // (calibration_file.hpp) fills this and nominal_orientations from a SensorArray.
  std::vector<int> sensor_ids;
  double max_mounting_deg = 10.0;
  // Consistency (Eq. 4) alert: sensor k is flagged when sqrt(E_k) > max(consistency_alert_ut,
  // consistency_alert_factor * median over sensors of sqrt(E_k)).
  double consistency_alert_ut = 1.0;
  double consistency_alert_factor = 4.0;
  // Precision gate (docs/calibration.md, "Precision"): the standard errors of a sensor's parameters,
  // scaled to precision_readings readings (sigma * sqrt(samples / precision_readings), so the bound
  // judges how well the attitudes and the noise determine the calibration, whatever N), must stay within
  // these. Defaults: above what a full-sphere acquisition of the paper's array gives at N = 2000 and
  // 0.15 uT noise (median worst axis: offset 6.1 nT, gain 0.019 %, angles 0.017 / 0.014 deg), below an
  // upper-hemisphere-only acquisition (21.9 nT, 0.058 %): docs/calibration.md, "Precision".
  double max_sigma_offset_ut = 0.020;   // any axis, uT
  double max_sigma_gain = 0.0003;       // any axis, relative (0.03 %)
  double max_sigma_angle_deg = 0.03;    // non-orthogonality angles and the rotation onto sensor 0
  std::size_t precision_readings = 2000;  // N the bounds refer to (>= 10)
  // false: sigmas out of bounds are warnings (Calibration::guidance) instead of reasons to reject.
  bool precision_gate = true;

  // Optional: called from calibrate()'s thread after each step of the refinement (one ellipsoid of
  // Stage 1, one rotation of Stage 2), with the steps done of the total, for a progress display. It
  // must not throw; it cannot stop the calibration.
  std::function<void(const CalibrationProgress&)> progress;

  // False (and a message in *error, when given) for a value out of range or not finite.
  bool IsValid(std::string* error = nullptr) const;
};

// One sensor's calibration and quality.
struct MAGTRACK_EXPORT SensorCalibration {
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();     // O, counts
  Eigen::Matrix3d T = Eigen::Matrix3d::Identity();      // lower-triangular, positive diagonal, T per count
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();      // sensor k axes -> sensor 0 axes (R_0 = I)

  double mounting_deg = 0.0;         // angle between R and the nominal R0^T Rk (0 without nominal orientations)

  // Derived, for people (the same information as T and R):
  Eigen::Vector3d gain = Eigen::Vector3d::Ones();       // |row i of T^-1| / nominal sensitivity
  Eigen::Vector3d non_orthogonality_deg = Eigen::Vector3d::Zero();  // (a, b, c) as in sim.hpp
  Eigen::Vector3d offset_ut = Eigen::Vector3d::Zero();  // T O in uT: the offset as a field, sensor axes
  // R = Rz(psi) Ry(theta) Rx(phi): (phi, theta, psi) in degrees, roll about x, pitch about y, yaw about z
  // (intrinsic z-y'-x'', theta in [-90, 90]).
  Eigen::Vector3d euler_deg = Eigen::Vector3d::Zero();

  // Standard errors (1 sigma) from the fit's normal equations scaled by its measured residual (NaN when
  // the sensor was not fitted). Offsets, gains and non-orthogonality from Stage 1; sigma_rotation_deg:
  // the components, about sensor k's axes, of the rotation vector of R's error (Stage 2 noise plus the
  // Stage-1 errors of sensors 0 and k carried through the alignment; zero for sensor 0, the reference).
  // With an arbitrary B0 (field_magnitude_given false) they hold given that scale.
  Eigen::Vector3d sigma_offset_ut = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d sigma_gain = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d sigma_non_orthogonality_deg = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d sigma_rotation_deg = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());

  // Temperature drift (calibrate_over_temperature; zero otherwise): at temperature t, with
  // dt = t - Calibration::temperature_c, the raw counts are divided by (1 + gain_drift_per_c * dt) per
  // axis and the offset field offset_drift_ut_per_c * dt is subtracted (sensor axes), see apply().
  Eigen::Vector3d offset_drift_ut_per_c = Eigen::Vector3d::Zero();  // uT/degC, sensor axes
  Eigen::Vector3d gain_drift_per_c = Eigen::Vector3d::Zero();       // 1/degC, relative
  Eigen::Vector3d sigma_offset_drift_ut_per_c = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  Eigen::Vector3d sigma_gain_drift_per_c = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());

  // Quality.
  std::size_t samples = 0;          // readings used (unsaturated)
  std::size_t saturated = 0;        // readings dropped as saturated
  double residual_rms_ut = 0.0;     // Stage 1, RMS of B0 - |b| over the readings used
  double alignment_rms_ut = 0.0;    // Stage 2, RMS of |b0 - R b_k| (0 for sensor 0)
  double coverage = 0.0;            // fraction of equal-area sphere cells visited
  double condition = 0.0;           // condition number of the column-scaled Stage-1 Jacobian
  double consistency = 0.0;         // E_k (Eq. 4) on the calibration set, T^2
  bool consistency_alert = false;
  int iterations = 0;               // Ceres iterations, Stage 1 + Stage 2
  bool accepted = false;
  std::vector<std::string> reasons;  // plain words, one per failed gate (empty when accepted)
};

struct MAGTRACK_EXPORT Calibration {
  std::vector<SensorCalibration> sensors;
  std::vector<int> ids;             // physical slot of each sensor (default 0..K-1), for RawFrame maps
  // Sensor 0's axes -> output frame (identity: fields come out in sensor 0's axes). Set it to sensor 0's
  // nominal orientation to get them in the array frame.
  Eigen::Matrix3d reference_orientation = Eigen::Matrix3d::Identity();
  double field_magnitude_ut = 0.0;  // B0 used, uT
  bool field_magnitude_given = false;  // false: B0 was arbitrary (see CalibrationOptions)
  double lsb_per_ut = 6.6;
  double full_scale_ut = 500.0;
  // degC of the set (NaN: unknown); with temperature compensation, the reference temperature the drift
  // coefficients refer to (the mean of the sets').
  double temperature_c = std::numeric_limits<double>::quiet_NaN();
  // The temperatures the calibration was measured over (both temperature_c for one set; NaN: unknown).
  double temperature_min_c = std::numeric_limits<double>::quiet_NaN();
  double temperature_max_c = std::numeric_limits<double>::quiet_NaN();
  bool temperature_compensated = false;  // the sensors' drift coefficients are measured (several sets)
  std::size_t readings = 0;
  // Metadata for the calibration file (calibration_file.hpp); calibrate() sets library_version only.
  std::string device_serial;        // empty: unknown
  std::string date;                 // when calibrated, ISO 8601 UTC (e.g. "2026-12-13T06:00:00Z"); empty: unknown
  std::string library_version;      // libmagtrack that computed it
  bool accepted = false;            // every sensor accepted
  std::vector<std::string> reasons;  // "sensor 3: ..." for each rejection, plus set-wide ones
  // What to do about the acquisition, in plain words (missing attitudes, imprecise parameters accepted
  // with CalibrationOptions::precision_gate = false); empty when nothing is to be done.
  std::vector<std::string> guidance;
  std::string summary;              // several lines, a table for people
  // The alert threshold on sqrt(E_k) that calibrate()'s consistency test applied (uT; Eq. 4, the
  // larger of CalibrationOptions::consistency_alert_ut and its factor times the median), so that a
  // report draws the line the test used. Not kept in the calibration file: NaN for a loaded one.
  double consistency_threshold_ut = std::numeric_limits<double>::quiet_NaN();

  std::size_t size() const { return sensors.size(); }
  // Number of calibration parameters, 9K + 3(K - 1) (Section 5).
  int num_parameters() const { return sensors.empty() ? 0 : static_cast<int>(12 * sensors.size() - 3); }

  // Raw counts of the K sensors (3K, x0 y0 z0 ...) -> out (tesla, output frame). out is resized only when
  // its size differs from K (no allocation otherwise). valid[k] = 0 for a rejected sensor, or one with a
  // count at full scale, or whose `saturation` bit is set (saturation: empty or K flags).
  void apply(std::span<const std::int16_t> counts, FieldFrame& out,
             std::span<const std::uint8_t> saturation = {}) const;
  // The same at the board's temperature (degC): a temperature-compensated calibration corrects each
  // sensor's gains and offsets for its drift from the reference temperature_c; NaN, or an uncompensated
  // calibration: no correction (as the overload above).
  void apply(std::span<const std::int16_t> counts, FieldFrame& out, std::span<const std::uint8_t> saturation,
             double board_temperature_c) const;
  // A decoded frame: column c is slot sensor_slot(frame.sensor_map, c); sensors absent from the frame
  // get valid = 0. Also copies sequence. Never throws, no allocation when out has K columns.
  void apply(const RawFrame& frame, FieldFrame& out) const noexcept;
  void apply(const RawFrame& frame, FieldFrame& out, double board_temperature_c) const noexcept;
};

// Computes the calibration. Throws magtrack::Error for input no calibration can come from: invalid
// options, K == 0, counts not 3K per reading, a non-finite or non-positive sensitivity or full scale,
// fewer than 10 readings (each sensor's ellipsoid has 9 parameters), or every reading identical.
// Anything else (a degenerate sensor, poor coverage, ...) gives a result with accepted == false and
// the reasons.
MAGTRACK_EXPORT Calibration calibrate(const CalibrationSet& set, const CalibrationOptions& options = {});

// Temperature compensation: sets of the same device taken at two or more temperatures (each set's
// temperature_c known; at least 2 C between the extremes). Each set is calibrated alone; per sensor and
// axis, the gains and offsets are then fitted linearly in temperature (weighted by their sigmas), giving
// the drift coefficients and their standard errors, and the calibration at the sets' mean temperature
// (non-orthogonality and rotation: the weighted mean over the sets). A sensor is accepted when every
// set accepts it. Throws magtrack::Error for no sets, a set without temperature, sets of different
// sensors or ranges, a temperature span under 2 C, or a set calibrate() throws for (its index named).
MAGTRACK_EXPORT Calibration calibrate_over_temperature(std::span<const CalibrationSet> sets,
                                                       const CalibrationOptions& options = {});

// Field directions seen by sensor k in the calibration's output frame (F R_k T_k (V - O), each reading
// of `set` the sensor did not saturate), counted on `bands` x 2 `bands` equal-area cells: row i is the
// band of z in [-1 + 2i / bands, -1 + 2 (i + 1) / bands), column j the azimuth atan2(y, x) in
// [-pi + j pi / bands, ...). For the report's coverage maps.
struct MAGTRACK_EXPORT CoverageMap {
  int bands = 0;
  std::vector<std::uint32_t> counts;  // bands x 2 bands, row-major
  std::uint32_t at(int band, int sector) const {
    return counts[static_cast<std::size_t>(band) * 2 * static_cast<std::size_t>(bands) + static_cast<std::size_t>(sector)];
  }
};
MAGTRACK_EXPORT CoverageMap coverage_map(const Calibration& calibration, const CalibrationSet& set, std::size_t sensor,
                                         int bands = 10);

// The table of Calibration::summary (per sensor: offsets uT, gains, non-orthogonality, Euler angles,
// residuals, coverage, condition, sqrt(E_k), verdict; then the verdict and the reasons).
MAGTRACK_EXPORT std::string describe_calibration(const Calibration& calibration);

// Eq. 4 on any homogeneous-field recording taken with this calibration's device.
struct MAGTRACK_EXPORT ConsistencyReport {
  std::vector<double> e;             // E_k, T^2 (NaN when sensor k had fewer than 2 usable readings)
  std::vector<double> rms_ut;        // sqrt(E_k), uT
  std::vector<std::uint8_t> alert;   // 1: anomalously large
  double threshold_ut = 0.0;         // the alert threshold applied to rms_ut
  std::size_t readings = 0;          // readings with at least 3 valid sensors
  std::string message;               // e.g. "sensor 5 is inconsistent (2.3 uT rms against 0.3 uT): ..."
  bool any_alert() const;
};
MAGTRACK_EXPORT ConsistencyReport consistency(const Calibration& calibration, const CalibrationSet& recording,
                              const CalibrationOptions& options = {});

// ---------------------------------------------------------------------------------------------------
// Temperature (paper Section 3: offsets drift by ~27 nT/degC and gains by 0.023 %/degC, so a calibration
// holds only near the temperatures it was taken at). At tracking time, compare the board's temperature
// with the calibration's range [temperature_min_c, temperature_max_c] (one temperature for a single
// set): more than threshold_c outside it -> recalibrate. Unknown on either side (NaN): says so, never a
// false alert. No allocation, never throws (cheap enough for every frame).
inline constexpr double kDefaultRecalibrationThresholdC = 5.0;

struct MAGTRACK_EXPORT TemperatureCheck {
  enum class Verdict : std::uint8_t {
    kOk,           // within the threshold
    kRecalibrate,  // more than threshold outside the calibrated range
    kUnknown,      // the calibration's or the reading's temperature is unknown (or the threshold is no
                   // positive number): nothing can be said
  };
  Verdict verdict = Verdict::kUnknown;
  double calibration_c = std::numeric_limits<double>::quiet_NaN();
  double reading_c = std::numeric_limits<double>::quiet_NaN();
  double calibration_min_c = std::numeric_limits<double>::quiet_NaN();  // the calibrated range
  double calibration_max_c = std::numeric_limits<double>::quiet_NaN();
  // reading - the nearest end of the calibrated range (0 inside it; reading - calibration_c for one set)
  double difference_c = std::numeric_limits<double>::quiet_NaN();
  double threshold_c = kDefaultRecalibrationThresholdC;

  bool recalibrate() const { return verdict == Verdict::kRecalibrate; }
  // One line for people, e.g. "temperature 31.5 C is 6.5 C above the calibration's 25.0 C (more than
  // 5.0 C): recalibrate".
  std::string message() const;
};
MAGTRACK_EXPORT const char* to_string(TemperatureCheck::Verdict v);

MAGTRACK_EXPORT TemperatureCheck check_temperature(const Calibration& calibration, double temperature_c,
                                   double threshold_c = kDefaultRecalibrationThresholdC) noexcept;

// A calibration with the datasheet sensitivity, zero offsets and the array's nominal orientations: the
// fallback when nothing better is known (errors of a few % and some uT: say so to the user).
MAGTRACK_EXPORT Calibration nominal_calibration(const SensorArray& array, double lsb_per_ut = 6.6, double full_scale_ut = 500.0);

}  // namespace magtrack
