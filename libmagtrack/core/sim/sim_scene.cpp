// Synthetic scenes: magnet trajectories, background fields, scene state.
#include <Eigen/Geometry>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <utility>

#include "magtrack/error.hpp"
#include "magtrack/sim.hpp"

namespace magtrack::sim {
namespace {

constexpr double kTwoPi = 2.0 * std::numbers::pi;

// A smooth signal in [-1, 1]: sum of three sinusoids with random amplitude, frequency and phase.
struct SmoothSignal {
  std::array<double, 3> amplitude{}, frequency{}, phase{};
  double norm = 1.0;

  static SmoothSignal draw(Rng& rng, double max_frequency) {
    SmoothSignal s;
    double sum = 0.0;
    for (std::size_t k = 0; k < 3; ++k) {
      s.amplitude[k] = rng.uniform(0.5, 1.0);
      s.frequency[k] = max_frequency * rng.uniform(0.2, 1.0);
      s.phase[k] = rng.uniform(0.0, kTwoPi);
      sum += s.amplitude[k];
    }
    s.norm = 1.0 / sum;
    return s;
  }
  double operator()(double t) const {
    double v = 0.0;
    for (std::size_t k = 0; k < 3; ++k) v += amplitude[k] * std::sin(kTwoPi * frequency[k] * t + phase[k]);
    return v * norm;
  }
};

}  // namespace

double cylinder_moment(double diameter, double thickness, double remanence) {
  const double volume = std::numbers::pi * 0.25 * diameter * diameter * thickness;
  return remanence * volume / (4.0 * std::numbers::pi * kMu0Over4Pi);
}

double default_magnet_moment() {
  return cylinder_moment(kDefaultMagnetDiameter, kDefaultMagnetThickness, kDefaultRemanence);
}

Eigen::Vector3d magnet_field(const Eigen::Vector3d& point, const Dipole& magnet, const MagnetShape& shape) {
  if (shape.model == MagnetShape::Model::kCylinder && shape.quadrature)
    return cylinder_field(point, magnet, shape.diameter, shape.thickness, shape.radial_nodes, shape.angular_nodes);
  return magtrack::magnet_field(point, magnet, shape.fit_model());
}

MagnetModel MagnetShape::fit_model() const {
  switch (model) {
    case Model::kPointDipole: return MagnetModel::point_dipole();
    case Model::kSphere: return MagnetModel::sphere(diameter);
    case Model::kCylinder: return MagnetModel::cylinder(diameter, thickness);
  }
  return MagnetModel::point_dipole();
}

MagnetShape MagnetShape::from(const MagnetModel& m) {
  switch (m.shape) {
    case MagnetModel::Shape::kPointDipole: return point_dipole();
    case MagnetModel::Shape::kSphere: return sphere(m.diameter > 0 ? m.diameter : kDefaultMagnetDiameter);
    case MagnetModel::Shape::kCylinder: return cylinder(m.diameter, m.height);
  }
  return point_dipole();
}

// --- MagnetTrajectory --------------------------------------------------------------------------------
MagnetTrajectory MagnetTrajectory::fixed(const Dipole& pose) {
  return MagnetTrajectory([pose](double) { return pose; });
}

MagnetTrajectory MagnetTrajectory::circle(double radius, double height, double period, double moment, double phase) {
  if (!(period > 0.0)) throw Error("MagnetTrajectory::circle: period must be positive");
  return MagnetTrajectory([=](double t) {
    const double a = phase + kTwoPi * t / period;
    const Eigen::Vector3d radial(std::cos(a), std::sin(a), 0.0);
    Dipole d;
    d.position = radius * radial + Eigen::Vector3d(0.0, 0.0, height);
    d.moment = moment * radial;
    return d;
  });
}

MagnetTrajectory MagnetTrajectory::z_sweep(double z_start, double z_end, double duration,
                                           const Eigen::Vector3d& direction, double moment) {
  if (!(duration > 0.0)) throw Error("MagnetTrajectory::z_sweep: duration must be positive");
  if (!(direction.norm() > 0.0)) throw Error("MagnetTrajectory::z_sweep: direction must be non-zero");
  const Eigen::Vector3d m = moment * direction.normalized();
  return MagnetTrajectory([=](double t) {
    const double s = std::clamp(t / duration, 0.0, 1.0);
    Dipole d;
    d.position = Eigen::Vector3d(0.0, 0.0, z_start + (z_end - z_start) * s);
    d.moment = m;
    return d;
  });
}

MagnetTrajectory MagnetTrajectory::random_smooth(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi,
                                                 std::uint64_t seed, double max_frequency, double moment) {
  if (!(hi.array() >= lo.array()).all()) throw Error("MagnetTrajectory::random_smooth: need lo <= hi");
  if (!(max_frequency > 0.0)) throw Error("MagnetTrajectory::random_smooth: max_frequency must be positive");
  Rng rng(seed);
  std::array<SmoothSignal, 5> sig;  // x, y, z, cos(theta), phi
  for (SmoothSignal& s : sig) s = SmoothSignal::draw(rng, max_frequency);
  const Eigen::Vector3d centre = 0.5 * (lo + hi), half = 0.5 * (hi - lo);
  return MagnetTrajectory([=](double t) {
    Dipole d;
    d.position = centre + Eigen::Vector3d(half[0] * sig[0](t), half[1] * sig[1](t), half[2] * sig[2](t));
    const double ct = 0.95 * sig[3](t);
    const double st = std::sqrt(1.0 - ct * ct);
    const double phi = std::numbers::pi * sig[4](t);
    d.moment = moment * Eigen::Vector3d(st * std::cos(phi), st * std::sin(phi), ct);
    return d;
  });
}

MagnetTrajectory MagnetTrajectory::custom(Function f) {
  if (!f) throw Error("MagnetTrajectory::custom: empty function");
  return MagnetTrajectory(std::move(f));
}

// --- BackgroundField ---------------------------------------------------------------------------------
BackgroundField BackgroundField::constant(const Eigen::Vector3d& field_array) {
  return BackgroundField([field_array](double) { return field_array; });
}

Eigen::Matrix3d rotating_array_attitude(double t, double period, double turns, const Eigen::Vector3d& axis) {
  const double angle = turns * kTwoPi * 0.5 * (1.0 - std::cos(kTwoPi * t / period));
  return Eigen::AngleAxisd(angle, axis.normalized()).toRotationMatrix();
}

BackgroundField BackgroundField::rotating_array(const Eigen::Vector3d& world_field, double period, double turns,
                                                const Eigen::Vector3d& axis) {
  if (!(period > 0.0)) throw Error("BackgroundField::rotating_array: period must be positive");
  if (!(axis.norm() > 0.0)) throw Error("BackgroundField::rotating_array: axis must be non-zero");
  return BackgroundField([=](double t) -> Eigen::Vector3d {
    return rotating_array_attitude(t, period, turns, axis).transpose() * world_field;
  });
}

namespace {
// Keyframe i of a tumble: a uniform random rotation (a normalised 4-d Gaussian) from its own generator.
Eigen::Quaterniond tumble_keyframe(std::uint64_t seed, std::int64_t i) {
  Rng rng(seed * 0x9E3779B97F4A7C15ull + static_cast<std::uint64_t>(i) * 0xBF58476D1CE4E5B9ull + 0x94D049BB133111EBull);
  const double w = rng.normal(), x = rng.normal(), y = rng.normal(), z = rng.normal();
  return Eigen::Quaterniond(w, x, y, z).normalized();
}
}  // namespace

Eigen::Matrix3d tumbling_attitude(double t, std::uint64_t seed, double dwell) {
  const double u = t / dwell;
  const double i = std::floor(u);
  const double f = u - i;
  const double eased = f * f * (3.0 - 2.0 * f);  // smoothstep: the angular velocity is 0 at the keyframes
  const auto k = static_cast<std::int64_t>(i);
  const Eigen::Quaterniond a = tumble_keyframe(seed, k);
  Eigen::Quaterniond b = tumble_keyframe(seed, k + 1);
  if (a.dot(b) < 0.0) b.coeffs() = -b.coeffs();  // the shorter way round
  return a.slerp(eased, b).toRotationMatrix();
}

BackgroundField BackgroundField::tumbling(const Eigen::Vector3d& world_field, std::uint64_t seed, double dwell) {
  if (!(dwell > 0.0) || !std::isfinite(dwell)) throw Error("BackgroundField::tumbling: dwell must be positive");
  return BackgroundField(
      [=](double t) -> Eigen::Vector3d { return tumbling_attitude(t, seed, dwell).transpose() * world_field; });
}

BackgroundField BackgroundField::custom(Function f) {
  if (!f) throw Error("BackgroundField::custom: empty function");
  return BackgroundField(std::move(f));
}

// --- Scene -------------------------------------------------------------------------------------------
Eigen::Vector3d SceneState::field_at(const Eigen::Vector3d& point) const {
  Eigen::Vector3d b = background;
  for (std::size_t j = 0; j < dipoles.size(); ++j)
    b += j < shapes.size() ? magnet_field(point, dipoles[j], shapes[j]) : dipole_field(point, dipoles[j]);
  return b;
}

SceneState Scene::at(double t) const {
  SceneState s;
  s.time = t;
  s.background = background.at(t);
  s.dipoles.reserve(magnets.size());
  s.shapes.reserve(magnets.size());
  for (const Magnet& m : magnets) {
    s.dipoles.push_back(m.trajectory.at(t));
    s.shapes.push_back(m.shape);
  }
  return s;
}

Scene Scene::paper_circle(double height) {
  Scene s;
  s.magnets.push_back({MagnetTrajectory::circle(10e-3, height), MagnetShape::point_dipole()});
  s.background = BackgroundField::constant();
  return s;
}

Scene Scene::paper_rotating(double height) {
  Scene s;
  s.magnets.push_back({MagnetTrajectory::circle(10e-3, height), MagnetShape::point_dipole()});
  s.background = BackgroundField::rotating_array();
  return s;
}

Scene Scene::paper_z_sweep() {
  Scene s;
  s.magnets.push_back({MagnetTrajectory::z_sweep(), MagnetShape::point_dipole()});
  s.background = BackgroundField::constant();
  return s;
}

namespace {
// A circle about the z axis at `height`, turning with `sign` (+1 anticlockwise), moment `moment_dir`
// (unit) in the magnet's radial frame: (radial, tangential, z) components.
MagnetTrajectory turning(double radius, double height, double period, double sign, const Eigen::Vector3d& moment_dir,
                         double phase) {
  const double m = default_magnet_moment();
  const Eigen::Vector3d u = moment_dir.normalized();
  return MagnetTrajectory::custom([=](double t) {
    const double a = phase + sign * kTwoPi * t / period;
    const Eigen::Vector3d radial(std::cos(a), std::sin(a), 0.0), tangential(-std::sin(a), std::cos(a), 0.0);
    Dipole d;
    d.position = radius * radial + Eigen::Vector3d(0.0, 0.0, height);
    d.moment = m * (u.x() * radial + u.y() * tangential + u.z() * Eigen::Vector3d::UnitZ());
    return d;
  });
}
}  // namespace

Scene Scene::two_magnets() {
  Scene s;
  s.magnets.push_back({turning(12e-3, 26e-3, 10.0, +1.0, Eigen::Vector3d::UnitX(), 0.0), MagnetShape::point_dipole()});
  s.magnets.push_back(
      {turning(12e-3, 34e-3, 10.0, -1.0, Eigen::Vector3d(0.3, 0.4, 1.0), std::numbers::pi / 2), MagnetShape::point_dipole()});
  s.background = BackgroundField::constant();
  return s;
}

Scene Scene::three_magnets() {
  Scene s;
  s.magnets.push_back({turning(12e-3, 26e-3, 10.0, +1.0, Eigen::Vector3d::UnitX(), 0.0), MagnetShape::point_dipole()});
  s.magnets.push_back(
      {turning(12e-3, 36e-3, 10.0, -1.0, Eigen::Vector3d(0.3, 0.4, 1.0), std::numbers::pi / 2), MagnetShape::point_dipole()});
  const double m = default_magnet_moment();
  s.magnets.push_back({MagnetTrajectory::custom([m](double t) {
                         Dipole d;
                         d.position = Eigen::Vector3d(18e-3 * std::sin(kTwoPi * t / 7.0), 5e-3, 31e-3);
                         d.moment = Eigen::Vector3d(0.0, m, 0.0);
                         return d;
                       }),
                       MagnetShape::point_dipole()});
  s.background = BackgroundField::constant();
  return s;
}

}  // namespace magtrack::sim
