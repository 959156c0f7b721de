#include "magtrack/precision.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <tuple>
#include <utility>

#include "base/stats.hpp"
#include "magtrack/dipole_model.hpp"
#include "magtrack/error.hpp"
#include "magtrack/sim.hpp"

namespace magtrack {

namespace {

constexpr double kRuleLow = 0.1;
constexpr double kRuleHigh = 10.0;

// The upper median of a copy (always one of the values: the median of counts is a count).
double median_of(std::vector<double> v) { return stats::upper_median(v); }

bool finite_axis(const GridAxis& a) { return std::isfinite(a.min) && std::isfinite(a.max) && std::isfinite(a.step); }

RuleVerdict verdict_of(int in_range, int below, int above, int parameters) {
  if (3 * in_range >= parameters) return RuleVerdict::kOk;
  return above > below ? RuleVerdict::kTooNear : RuleVerdict::kTooFar;
}

}  // namespace

std::size_t GridAxis::count() const {
  if (!finite_axis(*this) || !(step > 0.0) || max < min) return 0;
  const double n = std::floor((max - min) / step * (1.0 + 1e-9) + 1e-9);
  if (n > 1e9) return 0;
  return static_cast<std::size_t>(n) + 1;
}

std::vector<double> GridAxis::values() const {
  const std::size_t n = count();
  std::vector<double> v(n);
  for (std::size_t i = 0; i < n; ++i) v[i] = min + static_cast<double>(i) * step;
  return v;
}

PrecisionMapOptions::PrecisionMapOptions()
    : moment_magnitude(sim::default_magnet_moment()),
      moment_directions(default_directions()),
      background(sim::kDefaultEarthField),
      noise_sigma(sim::kDefaultNoiseSigma) {}

std::vector<Eigen::Vector3d> PrecisionMapOptions::default_directions() {
  std::vector<Eigen::Vector3d> d{Eigen::Vector3d::UnitX(), Eigen::Vector3d::UnitY(), Eigen::Vector3d::UnitZ()};
  for (const double sx : {1.0, -1.0})
    for (const double sy : {1.0, -1.0}) d.push_back(Eigen::Vector3d(sx, sy, 1.0).normalized());
  return d;
}

bool PrecisionMapOptions::set_parameters(int parameters) {
  switch (parameters) {
    case 9:
      moment_model = MomentModel::kFree;
      background_model = BackgroundModel::kFree;
      return true;
    case 8:
      moment_model = MomentModel::kKnownMagnitude;
      background_model = BackgroundModel::kFree;
      return true;
    case 7:
      moment_model = MomentModel::kKnownMagnitude;
      background_model = BackgroundModel::kKnownMagnitude;
      return true;
    default:
      return false;
  }
}

int PrecisionMapOptions::num_parameters() const { return fit_options().num_parameters(); }

DipoleFitOptions PrecisionMapOptions::fit_options() const {
  DipoleFitOptions o;
  o.num_dipoles = 1;
  o.moment_model = moment_model;
  o.moment_magnitude = moment_magnitude;
  o.background_model = background_model;
  o.background_magnitude = background.norm();
  o.background_vector = background;
  o.noise_sigma = noise_sigma;
  o.min_sensor_distance = 0.0;
  return o;
}

bool PrecisionMapOptions::IsValid(std::string* error) const {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  const std::pair<const char*, const GridAxis*> axes[] = {{"x", &x}, {"y", &y}, {"z", &z}};
  for (const auto& [name, a] : axes) {
    if (!finite_axis(*a)) return fail(fmt::format("{} range: min, max and step must be finite numbers", name));
    if (!(a->step > 0.0)) return fail(fmt::format("{} range: step {} m must be positive", name, a->step));
    if (a->max < a->min)
      return fail(fmt::format("{} range: max {} m is below min {} m", name, a->max, a->min));
    if (a->count() == 0) return fail(fmt::format("{} range: too many levels", name));
  }
  const double total = static_cast<double>(x.count()) * static_cast<double>(y.count()) * static_cast<double>(z.count());
  if (total > static_cast<double>(max_points))
    return fail(fmt::format("the grid has {:.0f} points, more than max_points = {}", total, max_points));
  if (!(moment_magnitude > 0.0 && std::isfinite(moment_magnitude)))
    return fail("moment_magnitude must be a positive finite number (A m^2)");
  if (moment_directions.empty()) return fail("moment_directions is empty");
  for (std::size_t i = 0; i < moment_directions.size(); ++i)
    if (!moment_directions[i].allFinite() || !(moment_directions[i].norm() > 0.0))
      return fail(fmt::format("moment_directions[{}] must be a finite non-zero vector", i));
  if (!background.allFinite()) return fail("background must be finite (T)");
  if (background_model == BackgroundModel::kKnownMagnitude && !(background.norm() > 0.0))
    return fail("a known-magnitude background (7 parameters) needs a non-zero background");
  if (!(noise_sigma > 0.0 && std::isfinite(noise_sigma))) return fail("noise_sigma must be a positive finite number (T)");
  if (!(min_sensor_distance >= 0.0 && std::isfinite(min_sensor_distance)))
    return fail("min_sensor_distance must be zero or a positive finite number (m)");
  return true;
}

const char* to_string(RuleVerdict v) {
  switch (v) {
    case RuleVerdict::kOk: return "ok";
    case RuleVerdict::kTooFar: return "too_far";
    case RuleVerdict::kTooNear: return "too_near";
  }
  return "?";
}

const char* to_string(PointStatus s) {
  switch (s) {
    case PointStatus::kOk: return "ok";
    case PointStatus::kSingular: return "singular";
    case PointStatus::kTooClose: return "too_close";
  }
  return "?";
}

RuleFigures rule_of_thumb(const SensorArray& array, const Eigen::Vector3d& position, const Eigen::Vector3d& moment,
                          const Eigen::Vector3d& b0, int parameters) {
  RuleFigures r;
  const double ambient = b0.norm();
  std::vector<double> ratios;
  ratios.reserve(array.size());
  const Dipole d{position, moment};
  for (const SensorPlacement& s : array.sensors) {
    const double field = dipole_field(s.position, d).norm();
    const double ratio = ambient > 0.0 ? field / ambient : std::numeric_limits<double>::infinity();
    ratios.push_back(ratio);
    if (ratio < kRuleLow)
      ++r.sensors_below;
    else if (ratio > kRuleHigh)
      ++r.sensors_above;
    else
      ++r.sensors_in_range;
  }
  r.ratio_max = ratios.empty() ? 0.0 : *std::max_element(ratios.begin(), ratios.end());
  r.ratio_median = median_of(ratios);
  r.verdict = verdict_of(r.sensors_in_range, r.sensors_below, r.sensors_above, parameters);
  return r;
}

namespace {

// The Cramer-Rao figures of one magnet state (false when the bound is singular there).
bool bound_figures(DipoleFit& fit, const DipoleState& truth, const PrecisionMapOptions& options, PrecisionFigures* f) {
  DipoleFitResult bound;
  if (!fit.cramer_rao_bound(truth, &bound) || !bound.dipoles[0].sigma_position.allFinite()) {
    *f = PrecisionFigures{};
    return false;
  }
  const DipoleEstimate& e = bound.dipoles[0];
  f->position_axis = e.sigma_position;
  f->position = e.sigma_position.norm();
  f->moment_relative =
      options.moment_model == MomentModel::kKnownMagnitude ? 0.0 : e.sigma_moment_magnitude / options.moment_magnitude;
  f->background = options.background_model == BackgroundModel::kFixed ? 0.0 : bound.sigma_background.norm();
  if (!std::isfinite(f->moment_relative)) f->moment_relative = PrecisionFigures::kInf;
  if (!std::isfinite(f->background)) f->background = PrecisionFigures::kInf;
  return true;
}

// The point's worst case and median over the moment directions, figure by figure.
void summarise_bounds(PrecisionPoint& p, std::vector<double>& scratch) {
  const std::size_t nd = p.per_direction.size();
  auto combine = [&](auto get) {
    for (std::size_t i = 0; i < nd; ++i) scratch[i] = get(p.per_direction[i]);
    return std::pair{*std::max_element(scratch.begin(), scratch.end()), median_of(scratch)};
  };
  std::tie(p.worst.position, p.median.position) = combine([](const PrecisionFigures& f) { return f.position; });
  for (int a = 0; a < 3; ++a)
    std::tie(p.worst.position_axis[a], p.median.position_axis[a]) =
        combine([a](const PrecisionFigures& f) { return f.position_axis[a]; });
  std::tie(p.worst.moment_relative, p.median.moment_relative) =
      combine([](const PrecisionFigures& f) { return f.moment_relative; });
  std::tie(p.worst.background, p.median.background) = combine([](const PrecisionFigures& f) { return f.background; });
  p.worst_direction = 0;
  for (std::size_t i = 1; i < nd; ++i)
    if (p.per_direction[i].position > p.per_direction[static_cast<std::size_t>(p.worst_direction)].position)
      p.worst_direction = static_cast<int>(i);
}

// The rule of thumb's worst direction (fewest sensors in range, then the lowest median ratio) and its
// medians over the directions.
void summarise_rules(PrecisionPoint& p, int parameters, std::vector<double>& scratch) {
  const std::size_t nd = p.rule_per_direction.size();
  std::size_t wr = 0;
  for (std::size_t i = 1; i < nd; ++i) {
    const RuleFigures& a = p.rule_per_direction[i];
    const RuleFigures& b = p.rule_per_direction[wr];
    if (a.sensors_in_range < b.sensors_in_range ||
        (a.sensors_in_range == b.sensors_in_range && a.ratio_median < b.ratio_median))
      wr = i;
  }
  p.rule_worst = p.rule_per_direction[wr];
  auto rule_median = [&](auto get) {
    for (std::size_t i = 0; i < nd; ++i) scratch[i] = get(p.rule_per_direction[i]);
    return median_of(scratch);
  };
  auto count_median = [&](auto get) { return static_cast<int>(rule_median(get)); };
  p.rule_median.ratio_max = rule_median([](const RuleFigures& r) { return r.ratio_max; });
  p.rule_median.ratio_median = rule_median([](const RuleFigures& r) { return r.ratio_median; });
  p.rule_median.sensors_in_range = count_median([](const RuleFigures& r) { return static_cast<double>(r.sensors_in_range); });
  p.rule_median.sensors_below = count_median([](const RuleFigures& r) { return static_cast<double>(r.sensors_below); });
  p.rule_median.sensors_above = count_median([](const RuleFigures& r) { return static_cast<double>(r.sensors_above); });
  p.rule_median.verdict = verdict_of(p.rule_median.sensors_in_range, p.rule_median.sensors_below,
                                     p.rule_median.sensors_above, parameters);
}

}  // namespace

PrecisionMap precision_map(const SensorArray& array, const PrecisionMapOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw Error("PrecisionMapOptions: " + why);
  array.validate();
  const DipoleFitOptions fo = options.fit_options();
  DipoleFit fit(array, fo);  // throws when the array has too few components for the model
  const int parameters = fo.num_parameters();

  PrecisionMap map;
  map.options = options;
  map.xs = options.x.values();
  map.ys = options.y.values();
  map.zs = options.z.values();
  map.points.reserve(map.xs.size() * map.ys.size() * map.zs.size());

  const std::size_t nd = options.moment_directions.size();
  std::vector<Eigen::Vector3d> moments;
  for (const Eigen::Vector3d& d : options.moment_directions) moments.push_back(d.normalized() * options.moment_magnitude);

  std::vector<double> scratch(nd);
  for (const double z : map.zs) {
    for (const double y : map.ys) {
      for (const double x : map.xs) {
        PrecisionPoint p;
        p.position = Eigen::Vector3d(x, y, z);
        p.nearest_sensor = std::numeric_limits<double>::infinity();
        for (const SensorPlacement& s : array.sensors)
          p.nearest_sensor = std::min(p.nearest_sensor, (s.position - p.position).norm());
        if (p.nearest_sensor < options.min_sensor_distance || !(p.nearest_sensor > 0.0)) {
          p.status = PointStatus::kTooClose;
          map.points.push_back(std::move(p));
          continue;
        }
        p.status = PointStatus::kOk;
        p.per_direction.resize(nd);
        p.rule_per_direction.resize(nd);
        for (std::size_t i = 0; i < nd; ++i) {
          DipoleState truth;
          truth.num_dipoles = 1;
          truth.dipoles[0] = Dipole{p.position, moments[i]};
          truth.background = options.background;
          if (!bound_figures(fit, truth, options, &p.per_direction[i])) p.status = PointStatus::kSingular;
          p.rule_per_direction[i] = rule_of_thumb(array, p.position, moments[i], options.background, parameters);
        }
        summarise_bounds(p, scratch);
        summarise_rules(p, parameters, scratch);
        map.points.push_back(std::move(p));
      }
    }
  }
  return map;
}

}  // namespace magtrack
