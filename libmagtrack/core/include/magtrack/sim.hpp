// Synthetic sensor model: raw IST8308 counts (and the truth behind them) for a scene of magnets and a
// background field, deterministic from a seed. Library code: users plan arrays with it, the tests and the
// firmware's host board feed on it. docs/simulation.md describes the model and its assumptions.
//
// Reading model of sensor k (the exact inverse of the calibration of paper Eq. 2 and the alignment of
// Eq. 3):
//     b_s = R^T B(p)  + n                       field in the sensor's orthonormal axes, n ~ N(0, sigma^2)
//     V   = T^-1 b_s + O                        raw counts (then clipped at full scale, rounded, clamped)
//     T   = (s G(temp) S)^-1                    lower-triangular, tesla per count
//     O   = T^-1 offset(temp)                   counts
// with R = nominal orientation * exp(mounting rotation) (sensor -> array), p = nominal position + position
// error, s the sensitivity (LSB per tesla), G = diag(gains), S the unit-row non-orthogonality matrix
// (lower-triangular). Hence B = R T (V - O) recovers the field exactly up to noise and quantisation.
#pragma once

#include "magtrack/defaults.hpp"
#include "magtrack/export.hpp"

#include <Eigen/Core>

#include <cstddef>
#include <cstdint>
#include <functional>
#include <random>
#include <utility>
#include <vector>

#include "magtrack/dipole_model.hpp"
#include "magtrack/field_frame.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/magnet_model.hpp"
#include "magtrack/raw_frame.hpp"

namespace magtrack::sim {

// ---------------------------------------------------------------------------------------------------
// Random numbers: std::mt19937_64 (bit-exact by the standard) and our own samplers, so a seed gives
// the same scene on every platform (std::normal_distribution is implementation-defined).
class MAGTRACK_EXPORT Rng {
 public:
  explicit Rng(std::uint64_t seed) : engine_(seed) {}
  double uniform();                              // [0, 1), 53 random bits
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  double normal();                               // N(0, 1), Marsaglia polar method
  Eigen::Vector3d normal3() { const double a = normal(), b = normal(), c = normal(); return {a, b, c}; }
  Eigen::Vector3d unit_vector();                 // uniform on the sphere
  std::uint64_t next_u64() { return engine_(); }
  std::mt19937_64& engine() { return engine_; }

 private:
  std::mt19937_64 engine_;
  double spare_ = 0.0;
  bool has_spare_ = false;
};

// ---------------------------------------------------------------------------------------------------
// IST8308 range. Sensitivities: 13.2 LSB/uT at +-200 uT, 6.6 LSB/uT at +-500 uT (docs/simulation.md
// gives the sources and what is assumed). Readings travel as 14-bit counts in [-8192, 8191].
enum class Range : std::uint8_t { k200uT, k500uT };
MAGTRACK_EXPORT double full_scale(Range r);          // T (200e-6 or 500e-6)
MAGTRACK_EXPORT double sensitivity(Range r);         // LSB per tesla (13.2e6 or 6.6e6)
inline constexpr int kCountMin = -8192;
inline constexpr int kCountMax = 8191;

// IST8308 figures from the paper's Table 1.
inline constexpr double kReferenceTemperatureC = 25.0;  // where offsets/gains are as drawn
inline constexpr double kGainTempco = 0.023e-2;         // 1/degC (0.023 %/degC)
inline constexpr double kOffsetTempco = 27e-9;          // T/degC
inline constexpr double kTypicalOffset = 300e-9;        // T
inline constexpr double kDefaultNoiseSigma = defaults::kNoiseSigma;  // T per axis (defaults.hpp)

// ---------------------------------------------------------------------------------------------------
// One sensor's departures from ideal. All angles in radians.
struct MAGTRACK_EXPORT SensorErrorOptions {
  double offset_sigma = kTypicalOffset;            // T per axis (normal)
  double gain_sigma = 0.03;                        // relative, per axis (normal): gains 1 +- 3 %
  double non_orthogonality_max = 1.0 * 0.017453292519943295;  // uniform in +-, each of 3 angles
  double mounting_max = 2.0 * 0.017453292519943295;           // uniform in +-, each rotation-vector component
  double position_sigma = 0.0;                     // m per axis (normal); 0: sensors where the PCB says
  double gain_tempco = kGainTempco;                // 1/degC, same for all axes
  double offset_tempco_sigma = kOffsetTempco;      // T/degC per axis (normal)
  // SyntheticArray::with_random_errors: the first sensor of the geometry (the calibration's sensor 0)
  // gets no mounting rotation (its draw is made and discarded, so the other sensors' errors are those
  // of the seed either way): the array frame is then the reference sensor's frame, the only frame a
  // homogeneous-field calibration can realise (Eq. 3 refers every sensor to sensor 0), so a calibration
  // measured on the simulated device is right for tracking with it. false: sensor 0 is misaligned too,
  // a systematic rotation of every calibrated field that no field calibration can see.
  bool reference_sensor_aligned = true;
};

struct MAGTRACK_EXPORT SensorErrorModel {
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();  // T, sensor axes, at kReferenceTemperatureC
  Eigen::Vector3d gain = Eigen::Vector3d::Ones();    // scale factor per axis (1 = datasheet sensitivity)
  // Non-orthogonality (a, b, c): the y axis is tilted by a towards x (in the xy plane); the z axis by b
  // towards x and by c towards y. The sensor's orthonormal frame has x along the x axis and y in the
  // plane of the x and y axes, which makes S (rows: the three sensing directions) lower-triangular.
  Eigen::Vector3d non_orthogonality = Eigen::Vector3d::Zero();
  // Rotation vector (axis * angle) applied on top of the nominal orientation, in the sensor frame:
  // R = nominal * exp([mounting_rotation]x).
  Eigen::Vector3d mounting_rotation = Eigen::Vector3d::Zero();
  Eigen::Vector3d position_error = Eigen::Vector3d::Zero();  // m, array frame
  double gain_tempco = 0.0;                                   // 1/degC
  Eigen::Vector3d offset_tempco = Eigen::Vector3d::Zero();   // T/degC, sensor axes

  static SensorErrorModel random(Rng& rng, const SensorErrorOptions& options = {});

  // S: unit sensing directions as rows, in the orthonormal sensor frame (lower-triangular).
  Eigen::Matrix3d sensing_directions() const;
  // G(temp) S: field (T, orthonormal sensor frame) -> channel value in "nominal tesla" (lower-triangular).
  Eigen::Matrix3d response(double temperature_c = kReferenceTemperatureC) const;
  // The calibration of paper Eq. 2 that exactly undoes this sensor: B_sensor = T (V - O).
  Eigen::Matrix3d T(double lsb_per_tesla, double temperature_c = kReferenceTemperatureC) const;  // T per count
  Eigen::Vector3d O(double lsb_per_tesla, double temperature_c = kReferenceTemperatureC) const;  // counts
  // Sensor axes -> array frame, including the mounting error.
  Eigen::Matrix3d R(const Eigen::Matrix3d& nominal_orientation) const;
  // Offset at a temperature, T, sensor axes.
  Eigen::Vector3d offset_at(double temperature_c) const;
};

// ---------------------------------------------------------------------------------------------------
// Magnets. Default: the paper's NdFeB disc, 2 mm diameter x 0.5 mm thick, Br = 1.3 T.
inline constexpr double kDefaultMagnetDiameter = 2e-3;   // m
inline constexpr double kDefaultMagnetThickness = 0.5e-3;  // m
inline constexpr double kDefaultRemanence = 1.3;         // T
// |m| = Br V / mu0 of a uniformly magnetised cylinder, A m^2.
MAGTRACK_EXPORT double cylinder_moment(double diameter, double thickness, double remanence);
MAGTRACK_EXPORT double default_magnet_moment();  // about 1.625e-3 A m^2

// How a magnet's field is computed.
struct MAGTRACK_EXPORT MagnetShape {
  enum class Model : std::uint8_t { kPointDipole, kCylinder, kSphere };
  Model model = Model::kPointDipole;
  double diameter = kDefaultMagnetDiameter;   // m (cylinder, sphere)
  double thickness = kDefaultMagnetThickness;  // m (cylinder only)
  // Cylinder: the closed form (magnet_model.hpp) unless `quadrature`, then the face-charge quadrature
  // of cylinder_field with these nodes (an independent check of the closed form).
  bool quadrature = false;
  int radial_nodes = 24;                       // Gauss-Legendre nodes over the face radius
  int angular_nodes = 64;                      // trapezoid nodes around the face

  static MagnetShape point_dipole() { return {}; }
  static MagnetShape cylinder(double diameter = kDefaultMagnetDiameter, double thickness = kDefaultMagnetThickness) {
    MagnetShape s;
    s.model = Model::kCylinder;
    s.diameter = diameter;
    s.thickness = thickness;
    return s;
  }
  // A uniformly magnetised sphere: exactly a dipole outside it.
  static MagnetShape sphere(double diameter = kDefaultMagnetDiameter) {
    MagnetShape s;
    s.model = Model::kSphere;
    s.diameter = diameter;
    return s;
  }
  // The same shape as the fit's model, and back.
  MagnetModel fit_model() const;
  static MagnetShape from(const MagnetModel& model);
};

// Field (T) at `point` of a cylinder uniformly magnetised along its axis, centred at magnet.position, axis
// along magnet.moment, with total moment magnet.moment (M = |m| / V). Computed from the two face charges
// sigma = +-M by Gauss-Legendre (radius) x trapezoid (angle) quadrature. Valid outside the magnet.
MAGTRACK_EXPORT Eigen::Vector3d cylinder_field(const Eigen::Vector3d& point, const Dipole& magnet, double diameter, double thickness,
                               int radial_nodes = 24, int angular_nodes = 64);

// Field of one magnet of either shape.
MAGTRACK_EXPORT Eigen::Vector3d magnet_field(const Eigen::Vector3d& point, const Dipole& magnet, const MagnetShape& shape);

// ---------------------------------------------------------------------------------------------------
// Scenes. Everything is in the array frame; time in seconds.
class MAGTRACK_EXPORT MagnetTrajectory {
 public:
  using Function = std::function<Dipole(double)>;

  // The magnet held still.
  static MagnetTrajectory fixed(const Dipole& pose);
  // Paper Fig. 5: circle of `radius` about the z axis in the plane z = height, moment radial (pointing
  // away from the axis), angle = phase + 2 pi t / period.
  static MagnetTrajectory circle(double radius = 10e-3, double height = 26e-3, double period = 10.0,
                                 double moment = default_magnet_moment(), double phase = 0.0);
  // Paper Fig. 7: along the array's z axis (x = y = 0) from z_start to z_end at constant speed over
  // `duration`, held at the ends; moment = moment * direction (normalised).
  static MagnetTrajectory z_sweep(double z_start = 26e-3, double z_end = 60e-3, double duration = 10.0,
                                  const Eigen::Vector3d& direction = Eigen::Vector3d::UnitX(),
                                  double moment = default_magnet_moment());
  // Smooth random motion inside the box [lo, hi]: each coordinate and the moment direction is a sum of
  // three sinusoids of random frequency (up to max_frequency, Hz) and phase. Deterministic from seed.
  static MagnetTrajectory random_smooth(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, std::uint64_t seed,
                                        double max_frequency = 0.5, double moment = default_magnet_moment());
  static MagnetTrajectory custom(Function f);

  Dipole at(double t) const { return f_(t); }

 private:
  explicit MagnetTrajectory(Function f) : f_(std::move(f)) {}
  Function f_;
};

// A typical laboratory background: about 46 uT, mostly vertical (array frame = world frame at rest).
inline const Eigen::Vector3d kDefaultEarthField{0.0, 20e-6, -42e-6};

class MAGTRACK_EXPORT BackgroundField {
 public:
  using Function = std::function<Eigen::Vector3d(double)>;

  static BackgroundField none() { return constant(Eigen::Vector3d::Zero()); }
  static BackgroundField constant(const Eigen::Vector3d& field_array = kDefaultEarthField);
  // Paper Fig. 6: the array (rigidly holding the magnet driver) turns about its own `axis` in a constant
  // world field, angle(t) = turns * 2 pi * (1 - cos(2 pi t / period)) / 2: out to `turns` turns and back
  // in one period. The background in the array frame is attitude(t)^T * world_field.
  static BackgroundField rotating_array(const Eigen::Vector3d& world_field = kDefaultEarthField, double period = 20.0,
                                        double turns = 1.0, const Eigen::Vector3d& axis = Eigen::Vector3d::UnitX());
  // The array turned smoothly through random attitudes (a calibration by hand, docs/calibration.md) in a
  // constant world field: tumbling_attitude(t, seed, dwell). The background in the array frame is
  // attitude(t)^T * world_field, so its modulus is constant.
  static BackgroundField tumbling(const Eigen::Vector3d& world_field, std::uint64_t seed, double dwell = 2.0);
  static BackgroundField custom(Function f);

  Eigen::Vector3d at(double t) const { return f_(t); }

 private:
  explicit BackgroundField(Function f) : f_(std::move(f)) {}
  Function f_;
};

// The array's attitude (array -> world) under rotating_array(period, turns, axis) at time t.
MAGTRACK_EXPORT Eigen::Matrix3d rotating_array_attitude(double t, double period, double turns, const Eigen::Vector3d& axis);
// A smooth random tumble: uniformly random attitudes (keyframes, one every `dwell` s, each drawn from
// its own seed so any t costs the same), joined by the shortest rotation with an eased angle (zero
// angular velocity at every keyframe: the motion and its rate are continuous). Deterministic from seed;
// defined for every t (t < 0 included).
MAGTRACK_EXPORT Eigen::Matrix3d tumbling_attitude(double t, std::uint64_t seed, double dwell = 2.0);

struct MAGTRACK_EXPORT Magnet {
  MagnetTrajectory trajectory;
  MagnetShape shape = {};
};

// The truth at one instant.
struct MAGTRACK_EXPORT SceneState {
  double time = 0.0;
  std::vector<Dipole> dipoles;       // array frame
  std::vector<MagnetShape> shapes;   // same size as dipoles
  Eigen::Vector3d background = Eigen::Vector3d::Zero();  // T, array frame

  // Total noise-free field at a point, T.
  Eigen::Vector3d field_at(const Eigen::Vector3d& point) const;
};

struct MAGTRACK_EXPORT Scene {
  std::vector<Magnet> magnets;
  BackgroundField background = BackgroundField::constant();

  SceneState at(double t) const;

  // Handy scenes from the paper (the magnet is the default disc, point-dipole model):
  static Scene paper_circle(double height = 26e-3);              // Fig. 5, static array
  static Scene paper_rotating(double height = 29e-3);            // Fig. 6, array turning about x
  static Scene paper_z_sweep();                                   // Fig. 7
  // Several magnets on crossing paths (docs/simulation.md), for two 4 x 4 boards at 15 mm pitch, 16 mm
  // apart (SensorArray::grid(4, 4, 15 mm, 0, 2)):
  //   two_magnets: A on a 12 mm circle at z = 26 mm, anticlockwise, moment radial; B on the same circle
  //   at z = 34 mm, clockwise, moment tilted from +z: they pass 8 mm apart (one above the other) twice
  //   in each 10 s period.
  //   three_magnets: A and B as above at z = 26 and 36 mm, and C along x at y = 5 mm, z = 31 mm
  //   (x = 18 mm sin(2 pi t / 7 s)), moment along +y: C passes 5 mm from A and from B.
  static Scene two_magnets();
  static Scene three_magnets();
};

// ---------------------------------------------------------------------------------------------------
// The simulated device.
struct MAGTRACK_EXPORT SyntheticFrame {
  std::uint64_t sequence = 0;
  double time = 0.0;
  double temperature_c = kReferenceTemperatureC;
  // Raw counts x0 y0 z0 x1 ... (3K, the column order of the SensorArray; the layout of RawFrame::counts).
  std::vector<std::int16_t> counts;
  // Per sensor: bit i set when axis i saturated (clipped at full scale or at the 14-bit range).
  std::vector<std::uint8_t> saturated;
  // True field + the same white noise that went into the counts, calibrated ideally: tesla, array frame,
  // no quantisation, no clipping. valid[] is all 1 (saturation is reported in `saturated` only).
  FieldFrame ideal;
  // Noise-free true field at each sensor's true position, T, array frame (3 x K).
  Eigen::Matrix3Xd truth;
  SceneState state;
};

class MAGTRACK_EXPORT SyntheticArray {
 public:
  SensorArray geometry;                   // nominal: what a tracker is told
  std::vector<SensorErrorModel> errors;   // one per sensor (same order)
  Eigen::Vector3d noise_sigma = Eigen::Vector3d::Constant(kDefaultNoiseSigma);  // T per sensor axis
  Range range = Range::k500uT;
  double temperature_c = kReferenceTemperatureC;

  // Ideal sensors (no errors) on `geometry`; geometry is validated.
  explicit SyntheticArray(SensorArray geometry);
  // Each sensor's errors drawn with SensorErrorModel::random from Rng(seed).
  static SyntheticArray with_random_errors(SensorArray geometry, std::uint64_t seed,
                                           const SensorErrorOptions& options = {});

  std::size_t size() const { return geometry.size(); }
  double lsb_per_tesla() const { return sensitivity(range); }

  // Exact calibration of sensor k at the current temperature (see the header comment).
  Eigen::Matrix3d T(std::size_t k) const;   // tesla per count, lower-triangular
  Eigen::Vector3d O(std::size_t k) const;   // counts
  Eigen::Matrix3d R(std::size_t k) const;   // sensor -> array
  // Where the sensors really are and how they are really turned.
  SensorArray true_geometry() const;

  // Noise-free field at the sensors' true positions (3 x K, T, array frame).
  Eigen::Matrix3Xd true_field(const SceneState& state) const;
  // One reading of the scene state.
  SyntheticFrame sample(const SceneState& state, Rng& rng, std::uint64_t sequence = 0) const;
  // Raw counts for fields given in each sensor's orthonormal frame (3 x K, tesla), no noise added.
  // Fills counts (3K) and saturated (K).
  void quantise(const Eigen::Matrix3Xd& sensor_field, std::vector<std::int16_t>& counts,
                std::vector<std::uint8_t>& saturated) const;
};

// The frame as FrameDecoder would hand it out: sensor_map has bit `id` set for every sensor, columns in
// ascending id order (the wire order; counts are reordered if the geometry lists ids otherwise),
// wire_seq = sequence mod 16384. Throws magtrack::Error if frame and geometry disagree in size.
MAGTRACK_EXPORT RawFrame to_raw_frame(const SyntheticFrame& frame, const SensorArray& geometry, std::uint64_t receive_time_ns = 0);

// Frames at a fixed rate: frame i is the scene at t0 + i / rate_hz, noise from Rng(seed).
class MAGTRACK_EXPORT SyntheticStream {
 public:
  SyntheticStream(SyntheticArray array, Scene scene, std::uint64_t seed, double rate_hz = defaults::kFrameRateHz,
                  double t0 = 0.0);
  SyntheticFrame next();
  std::uint64_t sequence() const { return sequence_; }
  const SyntheticArray& array() const { return array_; }
  const Scene& scene() const { return scene_; }

 private:
  SyntheticArray array_;
  Scene scene_;
  Rng rng_;
  double rate_hz_;
  double t0_;
  std::uint64_t sequence_ = 0;
};

}  // namespace magtrack::sim
