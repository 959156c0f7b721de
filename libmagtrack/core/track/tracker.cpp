#include "magtrack/tracker.hpp"

#include <Eigen/Dense>
#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <utility>
#include <vector>

#include "grid_projection.hpp"
#include "magtrack/error.hpp"

namespace magtrack {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
// Scaled units of the linear stage: mm, mA m^2, uT (dipole_model.hpp's constant).
constexpr double kMm = 1e3;
constexpr double kMilli = 1e3;
constexpr double kMicro = 1e6;

// Upper-tail standard normal quantile: z with P(Z > z) = p, by bisection on erfc (construction only).
double normal_upper_quantile(double p) {
  double lo = -40.0, hi = 40.0;
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    if (0.5 * std::erfc(mid / std::sqrt(2.0)) > p) lo = mid; else hi = mid;
  }
  return 0.5 * (lo + hi);
}

// Chi-square quantile with upper tail p for k dof (Wilson-Hilferty).
double chi2_upper_quantile(int k, double z) {
  const double kk = static_cast<double>(k);
  const double a = 2.0 / (9.0 * kk);
  const double t = 1.0 - a + z * std::sqrt(a);
  return kk * std::max(t, 0.0) * std::max(t, 0.0) * std::max(t, 0.0);
}

}  // namespace

const char* to_string(TrackStatus s) {
  switch (s) {
    case TrackStatus::kTracking: return "tracking";
    case TrackStatus::kReacquired: return "reacquired";
    case TrackStatus::kLost: return "lost";
    case TrackStatus::kMagnetAbsent: return "magnet_absent";
    case TrackStatus::kInvalidFrame: return "invalid_frame";
  }
  return "unknown";
}

bool TrackerOptions::IsValid(std::string* error) const {
  std::size_t sensors = 64;
  if (!fit.sensor_noise_sigma.empty()) sensors = fit.sensor_noise_sigma.size();
  else if (!fit.sensor_weight.empty()) sensors = fit.sensor_weight.size();
  return IsValid(sensors, error);
}

bool TrackerOptions::IsValid(std::size_t sensors, std::string* error) const {
  auto fail = [&](std::string why) {
    if (error != nullptr) *error = std::move(why);
    return false;
  };
  if (!fit.IsValid(sensors, error)) return false;
  if (fit.num_dipoles != 1) return fail(fmt::format("fit.num_dipoles = {}: the tracker follows one magnet", fit.num_dipoles));
  if (!volume_min.allFinite() || !volume_max.allFinite() || !(volume_min.array() <= volume_max.array()).all())
    return fail("volume_min/volume_max: need finite corners with volume_min <= volume_max on every axis");
  if (!(volume_margin >= 0 && std::isfinite(volume_margin))) return fail("volume_margin must be >= 0 (m)");
  if (!(grid_spacing > 0 && std::isfinite(grid_spacing))) return fail("grid_spacing must be positive (m)");
  const Eigen::Vector3d extent = volume_max - volume_min;
  double points = 1.0;
  for (int i = 0; i < 3; ++i) points *= std::round(extent[i] / grid_spacing) + 1.0;
  if (points > 1e6) return fail(fmt::format("grid_spacing gives {:.0f} grid points (limit 1e6)", points));
  if (!(near_sensor_radius >= 0 && std::isfinite(near_sensor_radius)) ||
      !(near_sensor_spacing >= 0 && std::isfinite(near_sensor_spacing)))
    return fail("near_sensor_radius and near_sensor_spacing must be >= 0 (m)");
  if (near_sensor_radius > 0 && near_sensor_spacing > 0 && near_sensor_radius / near_sensor_spacing > 50)
    return fail("near_sensor_radius / near_sensor_spacing > 50: too many near-field grid points");
  if (!(grid_min_sensor_distance >= 0 && std::isfinite(grid_min_sensor_distance)))
    return fail("grid_min_sensor_distance must be >= 0 (m)");
  if (cold_start_candidates < 1) return fail("cold_start_candidates must be >= 1");
  if (!(expected_moment >= 0 && std::isfinite(expected_moment))) return fail("expected_moment must be >= 0 (A m^2)");
  if (!(loss_tail_probability > 0 && loss_tail_probability < 0.5))
    return fail("loss_tail_probability must be in (0, 0.5)");
  if (!(max_chi2_per_dof >= 0 && std::isfinite(max_chi2_per_dof))) return fail("max_chi2_per_dof must be >= 0");
  if (!(max_moment_ratio >= 0 && std::isfinite(max_moment_ratio))) return fail("max_moment_ratio must be >= 0");
  if (!(min_moment >= 0 && std::isfinite(min_moment))) return fail("min_moment must be >= 0 (A m^2)");
  if (!motion.IsValid(error)) return false;
  return true;
}

struct Tracker::Impl {
  TrackerOptions options;
  SensorArray array;
  DipoleFit fit;
  MotionFilter motion;
  std::size_t k = 0;  // sensors

  // Per sensor, fixed: position (mm) and whitening weight s = weight / sigma^2 (1/uT^2; 0 = excluded).
  std::vector<Eigen::Vector3d> sensor_mm;
  std::vector<double> sensor_s;
  std::vector<double> sensor_planes_mm;  // distinct sensor z (mm), for the mirror seeds

  // Grid (mm), its shape, and per point the linear stage's result.
  struct Block {
    int first = 0, nx = 0, ny = 0, nz = 0;
    int sensor = -1;           // near-field block: the sensor it surrounds; -1: the main grid
    double reach_mm = 0.0;     // near-field block: its farthest point from that sensor
    int proj_first = 0, proj_end = 0;  // its points' slots in proj_points (first: a panel's first)
  };
  std::vector<Block> blocks;
  std::vector<int> point_block;  // block of each grid point
  std::vector<std::array<int, 3>> point_ijk;  // its indices in the block
  std::vector<Eigen::Vector3d> grid_mm;
  std::vector<std::uint8_t> grid_usable;
  std::vector<double> grid_chi2;
  // Precomputed linear stage for frames in which every sensor is used (the usual case): for usable
  // point g, with a_g = L_g L_g^T the 3x3 normal matrix of the moment (B0 eliminated) and R_g the 3 x 3K
  // map from the readings b to its right-hand side, P_g = L_g^-1 R_g (in grid_panels, at the point's
  // slot in proj_points), so that the linear stage's residual is chi2_g = c(b) - |P_g b|^2
  // with c(b) = sum s |b|^2 - |sum s b|^2 / sum s (free B0; with a fixed B0, b - B0 and no second term):
  // one matrix-vector product for the whole grid. Empty when the array is too large for it.
  std::vector<int> proj_points;  // per slot: its grid point, -1 for a slot that pads a block's last panel
  std::vector<int> proj_row;     // per grid point: its slot in proj_points, -1 when it has none
  tracker_detail::ProjectionPanels grid_panels;
  // Per slot, the linear stage's solution from z = P_g b: moment m = M_g z (M_g = L_g^-T) and background
  // B0 = mean(b) + N_g z (N_g = -sum(s D) M_g / sum s; 0 with a fixed background).
  std::vector<Eigen::Matrix3d> slot_moment_map, slot_background_map;
  Eigen::VectorXd proj_b;       // the frame's readings (uT, the fixed background subtracted)
  double proj_c = 0.0;          // their c(b)
  Eigen::Vector3d proj_mean = Eigen::Vector3d::Zero();  // their weighted mean (0 for a fixed background)
  bool projection_loaded = false;  // proj_b and the two above hold this frame's (load_projection)
  std::vector<double> slot_z2;  // per slot: |P_g b|^2 (scratch of grid_residuals)
  int active_sensors = 0;  // sensors with a positive weight
  std::vector<std::pair<double, int>> minima;
  std::size_t usable_points = 0;
  // The first stage's lattice: every other level of the main grid on each axis (its last level always
  // included), as main-grid point indices, x fastest.
  std::vector<int> coarse_points;
  // The coarse lattice's P_g, one slot per lattice point (zeros where a point has none), and |P_g b|^2.
  tracker_detail::ProjectionPanels coarse_panels;
  std::vector<double> coarse_z2;
  std::vector<std::uint8_t> block_active;  // per block: searched on this frame (choose_blocks)
  std::vector<double> sensor_deviation;    // per sensor, scratch of choose_blocks (uT)

  // Per frame: valid sensors' data (uT) and weights.
  std::vector<int> used;  // indices of sensors used this frame
  std::vector<Eigen::Vector3d> b_uT;
  int used_count = 0;

  std::vector<double> threshold;  // chi2/dof threshold by dof

  Pose pose;
  TrackerCounters counters;
  bool have_state = false;
  DipoleState state;
  int history = 0;  // good poses in prev_position (0..2), for the velocity prediction
  Eigen::Vector3d prev_position[2];
  double prev_time[2] = {0.0, 0.0};
  std::uint64_t prev_sequence[2] = {0, 0};

  DipoleFitResult scratch;
  DipoleFitResult cold_best;
  DipoleFitResult round_results[8];
  DipoleState seed;

  Impl(SensorArray a, TrackerOptions o)
      : options(std::move(o)), array(std::move(a)), fit(array, options.fit), motion(options.motion) {
    std::string why;
    k = array.size();
    if (!options.IsValid(k, &why)) throw Error("TrackerOptions: " + why);
    const DipoleFitOptions& f = options.fit;
    for (std::size_t i = 0; i < k; ++i) {
      sensor_mm.push_back(array.sensors[i].position * kMm);
      const double sigma = (f.sensor_noise_sigma.empty() ? f.noise_sigma : f.sensor_noise_sigma[i]) * kMicro;
      double s = (f.sensor_weight.empty() ? 1.0 : f.sensor_weight[i]) / (sigma * sigma);
      for (int id : f.excluded_sensor_ids)
        if (id == array.sensors[i].id) s = 0.0;
      sensor_s.push_back(s);
      const double z = sensor_mm.back().z();
      bool seen = false;
      for (double p : sensor_planes_mm) seen = seen || std::abs(p - z) < 1e-6;
      if (!seen && sensor_planes_mm.size() < 4) sensor_planes_mm.push_back(z);
    }
    const Eigen::Vector3d lo = options.volume_min * kMm, hi = options.volume_max * kMm;
    add_block(lo, hi, options.grid_spacing * kMm);
    // Near-field blocks: a finer grid in the cube of +-near_sensor_radius around each sensor, clipped to
    // the working volume (the field, and so the residual landscape, varies fastest there).
    if (options.near_sensor_radius > 0 && options.near_sensor_spacing > 0) {
      const double r = options.near_sensor_radius * kMm;
      for (const Eigen::Vector3d& s : sensor_mm) {
        const Eigen::Vector3d blo = (s.array() - r).max(lo.array()).matrix();
        const Eigen::Vector3d bhi = (s.array() + r).min(hi.array()).matrix();
        if (!(blo.array() < bhi.array()).all()) continue;
        add_block(blo, bhi, options.near_sensor_spacing * kMm);
        Block& nb = blocks.back();
        nb.sensor = static_cast<int>(&s - sensor_mm.data());
        nb.reach_mm = ((blo - s).cwiseAbs().cwiseMax((bhi - s).cwiseAbs())).norm();
      }
    }
    grid_chi2.assign(grid_mm.size(), kInf);
    block_active.assign(blocks.size(), 1);
    precompute_projection();
    make_coarse_lattice();
    sensor_deviation.assign(k, kInf);
    minima.reserve(grid_mm.size());
    used.assign(k, 0);
    b_uT.assign(k, Eigen::Vector3d::Zero());
    const double z = normal_upper_quantile(options.loss_tail_probability);
    threshold.assign(3 * k + 1, kInf);
    for (std::size_t d = 1; d <= 3 * k; ++d) {
      const int di = static_cast<int>(d);
      threshold[d] = options.max_chi2_per_dof > 0 ? options.max_chi2_per_dof
                                                  : chi2_upper_quantile(di, z) / static_cast<double>(di);
    }
    prev_position[0] = prev_position[1] = Eigen::Vector3d::Zero();
  }

  // Appends a structured block of grid points over [lo, hi] (mm) with about `pitch` (mm) spacing.
  void add_block(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double pitch) {
    Block b;
    b.first = static_cast<int>(grid_mm.size());
    auto levels = [&](int axis) { return static_cast<int>(std::round((hi[axis] - lo[axis]) / pitch)) + 1; };
    b.nx = levels(0);
    b.ny = levels(1);
    b.nz = levels(2);
    auto level = [&](int axis, int i, int n) {
      return n == 1 ? 0.5 * (lo[axis] + hi[axis]) : lo[axis] + (hi[axis] - lo[axis]) * i / (n - 1);
    };
    const double min_d = options.grid_min_sensor_distance * kMm;
    for (int l = 0; l < b.nz; ++l)
      for (int j = 0; j < b.ny; ++j)
        for (int i = 0; i < b.nx; ++i) {
          const Eigen::Vector3d p(level(0, i, b.nx), level(1, j, b.ny), level(2, l, b.nz));
          bool usable = true;
          for (const Eigen::Vector3d& s : sensor_mm) usable = usable && (s - p).norm() >= std::max(min_d, 1e-6);
          grid_mm.push_back(p);
          grid_usable.push_back(usable ? 1 : 0);
          point_block.push_back(static_cast<int>(blocks.size()));
          point_ijk.push_back({i, j, l});
          usable_points += usable ? 1 : 0;
        }
    blocks.push_back(b);
  }

  // Fills grid_panels / proj_points (see their comment), for the frames in which all weighted sensors
  // are used. Each block's points take consecutive slots from a panel's first, so that a block is
  // searched by whole panels.
  void precompute_projection() {
    std::vector<int> act;
    for (std::size_t i = 0; i < k; ++i)
      if (sensor_s[i] > 0) act.push_back(static_cast<int>(i));
    active_sensors = static_cast<int>(act.size());
    const int cols = static_cast<int>(3 * act.size());
    // Memory cap: 4e6 doubles per copy of the P_g (panels and rows: 64 MB; the paper array's grid needs
    // 2 x 1.4 MB).
    if (static_cast<double>(usable_points) * 3.0 * cols > 4e6 || act.empty()) return;
    std::vector<PointProjection> pg(grid_mm.size());  // p empty where the point has none
    std::vector<Eigen::Matrix3d> dm(act.size());
    Eigen::Matrix3Xd r(3, cols);
    int count = 0;
    for (std::size_t g = 0; g < grid_mm.size(); ++g)
      if (grid_usable[g] != 0 && point_projection(grid_mm[g], act, &dm, &r, &pg[g])) ++count;
    if (count == 0) return;
    constexpr int kLanes = tracker_detail::ProjectionPanels::kLanes;
    auto pad_to_panel = [&] {
      while (proj_points.size() % kLanes != 0) proj_points.push_back(-1);
    };
    proj_row.assign(grid_mm.size(), -1);
    for (Block& blk : blocks) {
      pad_to_panel();
      blk.proj_first = static_cast<int>(proj_points.size());
      for (int g = blk.first; g < blk.first + blk.nx * blk.ny * blk.nz; ++g) {
        if (pg[static_cast<std::size_t>(g)].p.cols() == 0) continue;
        proj_row[static_cast<std::size_t>(g)] = static_cast<int>(proj_points.size());
        proj_points.push_back(g);
      }
      blk.proj_end = static_cast<int>(proj_points.size());
    }
    pad_to_panel();
    grid_panels.reset(static_cast<int>(proj_points.size()), cols);
    slot_moment_map.assign(proj_points.size(), Eigen::Matrix3d::Zero());
    slot_background_map.assign(proj_points.size(), Eigen::Matrix3d::Zero());
    for (std::size_t slot = 0; slot < proj_points.size(); ++slot) {
      if (proj_points[slot] < 0) continue;
      const PointProjection& point = pg[static_cast<std::size_t>(proj_points[slot])];
      grid_panels.set(static_cast<int>(slot), point.p);
      slot_moment_map[slot] = point.moment_map;
      slot_background_map[slot] = point.background_map;
    }
    slot_z2.assign(proj_points.size(), 0.0);
    proj_b.setZero(cols);
  }

  struct PointProjection {
    Eigen::Matrix3Xd p;  // P_g
    Eigen::Matrix3d moment_map, background_map;  // M_g, N_g (see slot_moment_map)
  };

  // P = L^-1 R and the maps to m and B0 at grid position p (mm) over the sensors `act` (see
  // proj_points); false when singular. dm, r: scratch.
  bool point_projection(const Eigen::Vector3d& p, const std::vector<int>& act, std::vector<Eigen::Matrix3d>* dm,
                        Eigen::Matrix3Xd* r, PointProjection* out) const {
    Eigen::Matrix3d mm = Eigen::Matrix3d::Zero(), pm = Eigen::Matrix3d::Zero();
    double s_sum = 0.0;
    for (std::size_t u = 0; u < act.size(); ++u) {
      const double sw = sensor_s[static_cast<std::size_t>(act[u])];
      (*dm)[u] = moment_matrix(sensor_mm[static_cast<std::size_t>(act[u])] - p);
      mm.noalias() += sw * ((*dm)[u] * (*dm)[u]);
      pm += sw * (*dm)[u];
      s_sum += sw;
    }
    Eigen::Matrix3d a = mm;
    if (!background_fixed()) a.noalias() -= (pm * pm) / s_sum;
    const Eigen::LLT<Eigen::Matrix3d> llt(a);
    if (llt.info() != Eigen::Success) return false;
    for (std::size_t u = 0; u < act.size(); ++u) {
      const double sw = sensor_s[static_cast<std::size_t>(act[u])];
      Eigen::Matrix3d block = sw * (*dm)[u];
      if (!background_fixed()) block -= pm * (sw / s_sum);
      r->middleCols<3>(static_cast<Eigen::Index>(3 * u)) = block;
    }
    Eigen::Matrix3Xd pg = llt.matrixL().solve(*r);
    const Eigen::Matrix3d moment_map = llt.matrixU().solve(Eigen::Matrix3d::Identity());  // L^-T
    const Eigen::Matrix3d background_map =
        background_fixed() ? Eigen::Matrix3d::Zero() : Eigen::Matrix3d(-(pm * moment_map) / s_sum);
    if (!pg.allFinite() || !moment_map.allFinite() || !background_map.allFinite()) return false;
    out->p = std::move(pg);
    out->moment_map = moment_map;
    out->background_map = background_map;
    return true;
  }

  // dB/dm of a dipole at distance d (mm) in the scaled units: c (3 d d^T / r^5 - I / r^3).
  static Eigen::Matrix3d moment_matrix(const Eigen::Vector3d& d) {
    const double inv_r2 = 1.0 / d.squaredNorm();
    const double inv_r3 = inv_r2 * std::sqrt(inv_r2);
    Eigen::Matrix3d dm = (3.0 * kScaledFieldConstant * inv_r3 * inv_r2) * (d * d.transpose());
    dm.diagonal().array() -= kScaledFieldConstant * inv_r3;
    return dm;
  }

  void make_coarse_lattice() {
    const Block& b = blocks.front();
    const int shape[3] = {b.nx, b.ny, b.nz};
    std::vector<int> levels[3];
    for (int a = 0; a < 3; ++a) {
      for (int i = 0; i < shape[a]; i += 2) levels[a].push_back(i);
      if (levels[a].back() != shape[a] - 1) levels[a].push_back(shape[a] - 1);
    }
    for (int l : levels[2])
      for (int j : levels[1])
        for (int i : levels[0]) coarse_points.push_back(b.first + (l * b.ny + j) * b.nx + i);
    if (grid_panels.empty()) return;
    coarse_panels.reset(static_cast<int>(coarse_points.size()), grid_panels.columns());
    for (std::size_t n = 0; n < coarse_points.size(); ++n) {
      const int slot = proj_row[static_cast<std::size_t>(coarse_points[n])];
      if (slot >= 0) coarse_panels.copy(static_cast<int>(n), grid_panels, slot);
    }
    coarse_z2.assign(static_cast<std::size_t>(coarse_panels.panels() * tracker_detail::ProjectionPanels::kLanes), 0.0);
  }

  // Loads the readings into proj_b, proj_c and proj_mean and returns c(b) (see proj_points); false (and
  // no load) when the precomputed projection does not apply to the frame (not every weighted sensor
  // valid).
  bool load_projection(double* c) {
    if (grid_panels.empty() || used_count != active_sensors) return false;
    const Eigen::Vector3d bfix(fixed_background_uT(0), fixed_background_uT(1), fixed_background_uT(2));
    double bb = 0.0, s_sum = 0.0;
    Eigen::Vector3d sb = Eigen::Vector3d::Zero();
    for (int u = 0; u < used_count; ++u) {
      const auto uu = static_cast<std::size_t>(u);
      const double sw = sensor_s[static_cast<std::size_t>(used[uu])];
      const Eigen::Vector3d b = b_uT[uu] - bfix;
      proj_b.segment<3>(3 * u) = b;
      bb += sw * b.squaredNorm();
      sb += sw * b;
      s_sum += sw;
    }
    *c = background_fixed() ? bb : bb - sb.squaredNorm() / s_sum;
    proj_c = *c;
    proj_mean = background_fixed() ? Eigen::Vector3d::Zero() : Eigen::Vector3d(sb / s_sum);
    projection_loaded = true;
    return true;
  }

  // The first stage: the linear stage on the coarse lattice, its best local minimum refined by the full
  // fit. True when that fit is acceptable; most frames end here, at about a twentieth of the whole grid's
  // cost. The best local minimum (26 neighbours on the lattice) is the lowest point: no neighbour is
  // below it.
  bool coarse_search(const FieldFrame& frame, int* fits, bool* have) {
    double c = 0.0;
    if (!load_projection(&c)) return coarse_search_unprojected(frame, fits, have);
    // The lowest chi2 = c - |P b|^2 is the largest |P b|^2 (0: no projection).
    coarse_panels.squared_norms(0, coarse_panels.panels(), proj_b.data(), coarse_z2.data());
    int best = -1;
    double largest = 0.0;
    for (std::size_t n = 0; n < coarse_points.size(); ++n)
      if (coarse_z2[n] > largest) {
        largest = coarse_z2[n];
        best = static_cast<int>(n);
      }
    if (best < 0) return false;
    // On to the main grid's nearest minimum and between its points: the fit from there takes about
    // 3.2 iterations instead of 4.2 from the lattice point (of which one in twenty took 8 or more).
    double v = c - largest;
    double faces[3][2];
    int g = descend(coarse_points[static_cast<std::size_t>(best)], &v, faces);
    Eigen::Vector3d p = vertex(g, v, faces);
    // Near a sensor the main grid is too coarse for the steep residual (from there the fit took 9 to 17
    // iterations): on over the finer near-field block there, when that goes lower.
    const int near = near_block_point(p);
    double near_v = near >= 0 ? point_chi2(near) : kInf;
    if (near_v < kInf) {
      double near_faces[3][2];
      const int near_g = descend(near, &near_v, near_faces);
      if (near_v < v) {
        g = near_g;
        p = vertex(g, near_v, near_faces);
      }
    }
    grid_seed_at(static_cast<std::size_t>(g), p);
    return refine(frame, have, fits, *have ? &scratch : &cold_best);
  }

  // coarse_search for a frame without the precomputed projection: a linear solve per lattice point.
  bool coarse_search_unprojected(const FieldFrame& frame, int* fits, bool* have) {
    int best = -1;
    double lowest = kInf;
    for (std::size_t n = 0; n < coarse_points.size(); ++n) {
      const auto g = static_cast<std::size_t>(coarse_points[n]);
      Eigen::Vector3d m, b0;
      double chi2 = 0.0;
      if (grid_usable[g] != 0 && linear_solve(grid_mm[g], &m, &b0, &chi2) && m.squaredNorm() > 0 && chi2 < lowest) {
        lowest = chi2;
        best = static_cast<int>(n);
      }
    }
    if (best < 0) return false;
    grid_seed(static_cast<std::size_t>(coarse_points[static_cast<std::size_t>(best)]));
    return refine(frame, have, fits, *have ? &scratch : &cold_best);
  }

  // The point nearest p (mm) of the near-field block that holds p, of the nearest sensor's when several
  // do; -1 when none does.
  int near_block_point(const Eigen::Vector3d& p) const {
    int found = -1;
    double nearest = kInf;
    for (const Block& b : blocks) {
      if (b.sensor < 0) continue;
      const int n[3] = {b.nx, b.ny, b.nz};
      const Eigen::Vector3d& lo = grid_mm[static_cast<std::size_t>(b.first)];
      const Eigen::Vector3d& hi = grid_mm[static_cast<std::size_t>(b.first + b.nx * b.ny * b.nz - 1)];
      if (!((p.array() >= lo.array()).all() && (p.array() <= hi.array()).all())) continue;
      const double d = (sensor_mm[static_cast<std::size_t>(b.sensor)] - p).squaredNorm();
      if (d >= nearest) continue;
      int ijk[3];
      for (int a = 0; a < 3; ++a)
        ijk[a] = n[a] == 1 ? 0 : static_cast<int>(std::lround((p[a] - lo[a]) / (hi[a] - lo[a]) * (n[a] - 1)));
      nearest = d;
      found = b.first + (ijk[2] * b.ny + ijk[1]) * b.nx + ijk[0];
    }
    return found;
  }

  // The linear stage's chi2 at grid point g from its projection (kInf without one).
  double point_chi2(int g) const {
    const int slot = proj_row[static_cast<std::size_t>(g)];
    if (slot < 0) return kInf;
    const double z2 = grid_panels.project(slot, proj_b.data()).squaredNorm();
    return z2 > 0 ? proj_c - z2 : kInf;
  }

  // Steepest descent over the face neighbours in point g's block from g (chi2 *v) to a point without a
  // lower face neighbour (at most kMaxSteps steps): that point, its chi2 in *v and its neighbours' in
  // faces[axis][0] (below) and [1] (above), kInf past the block's edge or without a projection.
  int descend(int g, double* v, double faces[3][2]) const {
    constexpr int kMaxSteps = 8;
    const Block& b = blocks[static_cast<std::size_t>(point_block[static_cast<std::size_t>(g)])];
    const int n[3] = {b.nx, b.ny, b.nz}, stride[3] = {1, b.nx, b.nx * b.ny};
    int previous = -1;  // the point the last step left, whose chi2 is known
    double previous_chi2 = kInf;
    for (int step = 0;; ++step) {
      const auto& ijk = point_ijk[static_cast<std::size_t>(g)];
      int next = -1;
      double low = *v;
      for (int a = 0; a < 3; ++a)
        for (int side = 0; side < 2; ++side) {
          const int i = ijk[static_cast<std::size_t>(a)] + (side == 1 ? 1 : -1);
          const int neighbour = g + (side == 1 ? 1 : -1) * stride[a];
          double& f = faces[a][side];
          f = i < 0 || i >= n[a] ? kInf : neighbour == previous ? previous_chi2 : point_chi2(neighbour);
          if (f < low) {
            low = f;
            next = neighbour;
          }
        }
      if (next < 0 || step == kMaxSteps) return g;
      previous = g;
      previous_chi2 = *v;
      g = next;
      *v = low;
    }
  }

  // The seed position about grid point g (chi2 v, face neighbours' faces): per axis, the vertex of
  // the parabola through log chi2 at g and its two neighbours, at most half way to one. In log chi2: over
  // a grid pitch the residual rises by orders of magnitude, which a parabola in chi2 fits worse (the fit
  // took more iterations from its vertex).
  Eigen::Vector3d vertex(int g, double v, const double faces[3][2]) const {
    const Block& b = blocks[static_cast<std::size_t>(point_block[static_cast<std::size_t>(g)])];
    const int n[3] = {b.nx, b.ny, b.nz}, stride[3] = {1, b.nx, b.nx * b.ny};
    Eigen::Vector3d p = grid_mm[static_cast<std::size_t>(g)];
    if (!(v > 0)) return p;
    const double lv = std::log(v);
    for (int a = 0; a < 3; ++a) {
      const double below = faces[a][0], above = faces[a][1];
      if (!(below > 0 && above > 0 && below < kInf && above < kInf)) continue;
      const double pitch = (grid_mm[static_cast<std::size_t>(b.first + (n[a] - 1) * stride[a])][a] -
                            grid_mm[static_cast<std::size_t>(b.first)][a]) / (n[a] - 1);
      const double lb = std::log(below), la = std::log(above);
      const double curvature = lb - 2.0 * lv + la;
      if (!(curvature > 0)) continue;
      p[a] += std::clamp(0.5 * (lb - la) / curvature, -0.5, 0.5) * pitch;
    }
    return p;
  }

  // Chooses the grid blocks to search on the loaded frame (block_active); true when a block was left out.
  // The main grid always; a near-field block only when its sensor's reading departs from the frame's
  // mean reading (the background for a fixed background) by at least half the field the expected
  // moment makes at the block's farthest point (its weakest, equatorial field, |m| c / r^3): a magnet
  // inside the block makes at least that much on the sensor, and most frames have no magnet near any
  // sensor. all_blocks, an invalid or unweighted sensor, or no expected moment: every block.
  bool choose_blocks(bool all_blocks) {
    std::fill(block_active.begin(), block_active.end(), std::uint8_t{1});
    const double expected = expected_magnitude();
    if (all_blocks || !(expected > 0) || used_count == 0) return false;
    Eigen::Vector3d ref = Eigen::Vector3d::Zero();
    if (background_fixed()) {
      ref = Eigen::Vector3d(fixed_background_uT(0), fixed_background_uT(1), fixed_background_uT(2));
    } else {
      for (int u = 0; u < used_count; ++u) ref += b_uT[static_cast<std::size_t>(u)];
      ref /= used_count;
    }
    std::fill(sensor_deviation.begin(), sensor_deviation.end(), kInf);  // not used this frame: search
    for (int u = 0; u < used_count; ++u)
      sensor_deviation[static_cast<std::size_t>(used[static_cast<std::size_t>(u)])] =
          (b_uT[static_cast<std::size_t>(u)] - ref).norm();
    bool skipped = false;
    for (std::size_t n = 0; n < blocks.size(); ++n) {
      const Block& b = blocks[n];
      if (b.sensor < 0) continue;
      const double r = b.reach_mm;
      const double weakest = kScaledFieldConstant * expected * kMilli / (r * r * r);
      if (sensor_deviation[static_cast<std::size_t>(b.sensor)] < 0.5 * weakest) {
        block_active[n] = 0;
        skipped = true;
      }
    }
    return skipped;
  }

  // The linear stage's chi2 at every grid point of the active blocks (kInf elsewhere, where unusable or
  // singular).
  void grid_residuals() {
    std::fill(grid_chi2.begin(), grid_chi2.end(), kInf);
    double c = 0.0;
    if (load_projection(&c)) {
      constexpr int kLanes = tracker_detail::ProjectionPanels::kLanes;
      for (std::size_t n = 0; n < blocks.size(); ++n) {
        if (block_active[n] == 0) continue;
        const Block& b = blocks[n];
        const int first_panel = b.proj_first / kLanes, end_panel = (b.proj_end + kLanes - 1) / kLanes;
        grid_panels.squared_norms(first_panel, end_panel, proj_b.data(),
                                  slot_z2.data() + static_cast<std::ptrdiff_t>(first_panel) * kLanes);
        for (int p = b.proj_first; p < b.proj_end; ++p) {
          const double z2 = slot_z2[static_cast<std::size_t>(p)];
          const int g = proj_points[static_cast<std::size_t>(p)];
          if (g >= 0 && z2 > 0) grid_chi2[static_cast<std::size_t>(g)] = c - z2;
        }
      }
      return;
    }
    for (std::size_t g = 0; g < grid_mm.size(); ++g) {
      if (grid_usable[g] == 0 || block_active[static_cast<std::size_t>(point_block[g])] == 0) continue;
      Eigen::Vector3d m, b0;
      double chi2 = 0.0;
      if (linear_solve(grid_mm[g], &m, &b0, &chi2) && m.squaredNorm() > 0) grid_chi2[g] = chi2;
    }
  }

  // The local minima of the active blocks' grid_chi2 into `minima` (unsorted).
  void collect_minima() {
    minima.clear();
    for (std::size_t n = 0; n < blocks.size(); ++n) {
      if (block_active[n] == 0) continue;
      const Block& b = blocks[n];
      const int end = b.first + b.nx * b.ny * b.nz;
      for (int g = b.first; g < end; ++g)
        if (is_local_minimum(g)) minima.emplace_back(grid_chi2[static_cast<std::size_t>(g)], g);
    }
  }

  // Seed from the linear stage at grid point g.
  void grid_seed(std::size_t g) { grid_seed_at(g, grid_mm[g]); }

  // Seed at position p (mm) with the moment and background of the linear stage at grid point g (from
  // the precomputed projection when loaded: no solve).
  void grid_seed_at(std::size_t g, const Eigen::Vector3d& p) {
    Eigen::Vector3d m = Eigen::Vector3d::Zero(), b0 = Eigen::Vector3d::Zero();
    const int slot = projection_loaded ? proj_row[g] : -1;
    if (slot >= 0) {
      const auto s = static_cast<std::size_t>(slot);
      const Eigen::Vector3d z = grid_panels.project(slot, proj_b.data());
      m = slot_moment_map[s] * z;
      b0 = proj_mean + slot_background_map[s] * z +
           Eigen::Vector3d(fixed_background_uT(0), fixed_background_uT(1), fixed_background_uT(2));
    } else {
      double c = 0.0;
      linear_solve(grid_mm[g], &m, &b0, &c);
    }
    make_seed(p, m, b0);
  }

  double thr(int dof) const {
    if (dof < 1) return kInf;
    return threshold[std::min(static_cast<std::size_t>(dof), threshold.size() - 1)];
  }

  bool acceptable(const DipoleFitResult& r) const {
    // A fit that ran out of iterations but explains the frame to within the noise (chi-square test) is
    // as good as a converged one: near a sensor the last digits converge slowly, not the estimate.
    const bool finished = r.ok() || r.termination == FitTermination::kHitIterationLimit;
    if (!(finished && r.chi2_per_dof <= thr(r.dof) && std::isfinite(r.chi2) && r.num_dipoles == 1)) return false;
    const Eigen::Vector3d& p = r.dipoles[0].position;
    const double expected = expected_magnitude();
    if (options.max_moment_ratio > 0 && expected > 0 && r.dipoles[0].moment_magnitude > options.max_moment_ratio * expected)
      return false;
    for (int a = 0; a < 3; ++a) {
      const double sig = r.dipoles[0].sigma_position[a];
      const double g = std::max(options.volume_margin, std::isfinite(sig) ? 3.0 * sig : 0.0);
      if (p[a] < options.volume_min[a] - g || p[a] > options.volume_max[a] + g) return false;
    }
    return true;
  }

  // a ranks above b: acceptable, then converged, then the lower chi-square.
  bool better(const DipoleFitResult& a, const DipoleFitResult& b) const {
    const int ra = acceptable(a) ? 2 : (a.ok() ? 1 : 0);
    const int rb = acceptable(b) ? 2 : (b.ok() ? 1 : 0);
    if (ra != rb) return ra > rb;
    return a.chi2 < b.chi2;
  }

  // Fills used / b_uT; false when the frame cannot be fitted.
  bool load(const FieldFrame& frame) {
    used_count = 0;
    projection_loaded = false;
    if (frame.valid.size() != k || static_cast<std::size_t>(frame.field.cols()) != k || frame.field.rows() != 3)
      return false;
    for (std::size_t i = 0; i < k; ++i) {
      if (frame.valid[i] == 0) continue;
      const auto col = frame.field.col(static_cast<Eigen::Index>(i));
      if (!col.allFinite()) return false;
      if (sensor_s[i] <= 0.0) continue;
      b_uT[static_cast<std::size_t>(used_count)] = col * kMicro;
      used[static_cast<std::size_t>(used_count)] = static_cast<int>(i);
      ++used_count;
    }
    return 3 * used_count > options.fit.num_parameters();
  }

  double fixed_background_uT(int axis) const {
    return options.fit.background_model == BackgroundModel::kFixed ? options.fit.background_vector[axis] * kMicro : 0.0;
  }
  bool background_fixed() const { return options.fit.background_model == BackgroundModel::kFixed; }

  // Background-only model on the loaded frame: chi2 and dof; *b0 in tesla.
  double background_only(Eigen::Vector3d* b0, int* dof) const {
    double s_sum = 0.0;
    Eigen::Vector3d sb = Eigen::Vector3d::Zero();
    for (int u = 0; u < used_count; ++u) {
      const double s = sensor_s[static_cast<std::size_t>(used[static_cast<std::size_t>(u)])];
      s_sum += s;
      sb.noalias() += s * b_uT[static_cast<std::size_t>(u)];
    }
    Eigen::Vector3d mean = sb / s_sum;
    if (background_fixed()) mean = options.fit.background_vector * kMicro;
    double chi2 = 0.0;
    for (int u = 0; u < used_count; ++u)
      chi2 += sensor_s[static_cast<std::size_t>(used[static_cast<std::size_t>(u)])] *
              (b_uT[static_cast<std::size_t>(u)] - mean).squaredNorm();
    *dof = 3 * used_count - (background_fixed() ? 0 : 3);
    *b0 = mean / kMicro;
    return chi2;
  }

  // Linear stage at position p (mm): m (mA m^2), B0 (uT), chi2. False when singular.
  bool linear_solve(const Eigen::Vector3d& p, Eigen::Vector3d* m, Eigen::Vector3d* b0, double* chi2) const {
    Eigen::Matrix3d mm = Eigen::Matrix3d::Zero();  // sum s D D
    Eigen::Matrix3d pm = Eigen::Matrix3d::Zero();  // sum s D
    Eigen::Vector3d q = Eigen::Vector3d::Zero();   // sum s D b
    Eigen::Vector3d sb = Eigen::Vector3d::Zero();  // sum s b
    double s_sum = 0.0, bb = 0.0;
    const Eigen::Vector3d bfix(fixed_background_uT(0), fixed_background_uT(1), fixed_background_uT(2));
    for (int u = 0; u < used_count; ++u) {
      const auto uu = static_cast<std::size_t>(u);
      const auto si = static_cast<std::size_t>(used[uu]);
      const double s = sensor_s[si];
      const Eigen::Vector3d d = sensor_mm[si] - p;
      const double inv_r2 = 1.0 / d.squaredNorm();
      const double inv_r = std::sqrt(inv_r2);
      const double inv_r3 = inv_r * inv_r2;
      const double inv_r5 = inv_r3 * inv_r2;
      Eigen::Matrix3d dm;
      dm.noalias() = (3.0 * kScaledFieldConstant * inv_r5) * (d * d.transpose());
      dm.diagonal().array() -= kScaledFieldConstant * inv_r3;
      const Eigen::Vector3d b = b_uT[uu] - bfix;
      mm.noalias() += s * (dm * dm);
      pm.noalias() += s * dm;
      q.noalias() += s * (dm * b);
      sb.noalias() += s * b;
      s_sum += s;
      bb += s * b.squaredNorm();
    }
    Eigen::Matrix3d a = mm;
    Eigen::Vector3d rhs = q;
    if (!background_fixed()) {
      a.noalias() -= (pm * pm) / s_sum;  // pm is symmetric
      rhs.noalias() -= pm * sb / s_sum;
    }
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(a);
    if (ldlt.info() != Eigen::Success) return false;
    *m = ldlt.solve(rhs);
    if (background_fixed()) {
      *b0 = bfix;
      *chi2 = bb - m->dot(q);
    } else {
      *b0 = (sb - pm * *m) / s_sum;
      *chi2 = bb - m->dot(q) - b0->dot(sb);
    }
    return m->allFinite() && b0->allFinite() && std::isfinite(*chi2);
  }

  bool is_local_minimum(int gidx) const {
    const Block& b = blocks[static_cast<std::size_t>(point_block[static_cast<std::size_t>(gidx)])];
    const int nx = b.nx, ny = b.ny, nz = b.nz;
    const auto& ijk = point_ijk[static_cast<std::size_t>(gidx)];
    const int i = ijk[0], j = ijk[1], l = ijk[2];
    const double c = grid_chi2[static_cast<std::size_t>(gidx)];
    if (!(c < kInf)) return false;
    // A neighbour ranks lower: smaller chi2, or equal with a smaller index (so plateaus give one minimum).
    auto lower = [&](int ii, int jj, int ll) {
      if (ii < 0 || jj < 0 || ll < 0 || ii >= nx || jj >= ny || ll >= nz) return false;
      const int n = b.first + (ll * ny + jj) * nx + ii;
      const double cn = grid_chi2[static_cast<std::size_t>(n)];
      return cn < c || (cn == c && n < gidx);
    };
    // The six face neighbours first: nearly every point that is not a minimum has a lower one.
    if (lower(i - 1, j, l) || lower(i + 1, j, l) || lower(i, j - 1, l) || lower(i, j + 1, l) || lower(i, j, l - 1) ||
        lower(i, j, l + 1))
      return false;
    for (int dl = -1; dl <= 1; ++dl)
      for (int dj = -1; dj <= 1; ++dj)
        for (int di = -1; di <= 1; ++di) {
          if (std::abs(di) + std::abs(dj) + std::abs(dl) < 2) continue;  // itself and the faces: done
          if (lower(i + di, j + dj, l + dl)) return false;
        }
    return true;
  }

  double expected_magnitude() const {
    return options.fit.moment_model == MomentModel::kKnownMagnitude ? options.fit.moment_magnitude
                                                                     : options.expected_moment;
  }

  void make_seed(const Eigen::Vector3d& p_mm, const Eigen::Vector3d& m_mA, const Eigen::Vector3d& b0_uT) {
    seed.num_dipoles = 1;
    seed.dipoles[0].position = p_mm / kMm;
    Eigen::Vector3d m = m_mA / kMilli;
    const double expected = expected_magnitude();
    const double norm = m.norm();
    if (expected > 0 && norm > 0) m *= expected / norm;
    if (!(norm > 0)) m = Eigen::Vector3d(0.0, 0.0, expected > 0 ? expected : 1e-3);
    seed.dipoles[0].moment = m;
    seed.background = b0_uT / kMicro;
  }

  // Refines the current seed; keeps the best in cold_best. Returns the fit's acceptability. `out` may be
  // cold_best itself when there is no best yet (no copy).
  bool refine(const FieldFrame& frame, bool* have, int* fits, DipoleFitResult* out) {
    fit.fit(frame, seed, out);
    ++*fits;
    if (!*have || better(*out, cold_best)) {
      if (out != &cold_best) cold_best = *out;
      *have = true;
    }
    return acceptable(*out);
  }

  // The cold start on the loaded frame; the best attempt in cold_best. True when acceptable. First over
  // the blocks choose_blocks picks; when that finds nothing acceptable and blocks were left out, again
  // over the whole grid.
  bool run_cold(const FieldFrame& frame, int* fits) {
    bool have = false;
    if (coarse_search(frame, fits, &have)) return true;
    const bool partial = choose_blocks(false);
    if (search(frame, fits, &have)) return true;
    if (!partial) return false;
    choose_blocks(true);
    return search(frame, fits, &have);
  }

  // One cold-start search over the active blocks: the grid's local minima, best first, refined by the
  // full fit until one is acceptable (an acceptable fit passes the chi-square test at the noise level,
  // inside the volume: the remaining, higher minima are not tried), then the fallbacks below.
  bool search(const FieldFrame& frame, int* fits, bool* have_best) {
    bool& have = *have_best;
    grid_residuals();
    collect_minima();
    const std::size_t n1 = std::min(minima.size(), static_cast<std::size_t>(options.cold_start_candidates));
    const std::size_t n2 = std::min(minima.size(), 2 * n1);
    std::partial_sort(minima.begin(), minima.begin() + static_cast<std::ptrdiff_t>(n2), minima.end());
    const std::size_t kept = std::min<std::size_t>(n1, std::size(round_results));
    for (std::size_t c = 0; c < n1; ++c) {
      const auto g = static_cast<std::size_t>(minima[c].second);
      grid_seed(g);
      DipoleFitResult& out = c < kept ? round_results[c] : scratch;
      if (refine(frame, &have, fits, &out)) return true;
    }
    // Continue the best attempt (a start very near a sensor can stop short of the minimum).
    for (int again = 0; again < 2 && have && cold_best.num_dipoles == 1 && cold_best.dipoles[0].position.allFinite();
         ++again) {
      seed = cold_best.state();
      if (refine(frame, &have, fits, &scratch)) return true;
    }
    // Second round: the next local minima, then the mirror images of the first round's results through
    // each sensor plane (moment and background from the linear stage at the mirrored position).
    for (std::size_t c = n1; c < n2; ++c) {
      const auto g = static_cast<std::size_t>(minima[c].second);
      grid_seed(g);
      if (refine(frame, &have, fits, &scratch)) return true;
    }
    for (std::size_t c = 0; c < kept; ++c) {
      if (round_results[c].num_dipoles != 1 || !round_results[c].dipoles[0].position.allFinite()) continue;
      const Eigen::Vector3d p = round_results[c].dipoles[0].position * kMm;
      for (double plane : sensor_planes_mm) {
        Eigen::Vector3d mp = p;
        mp.z() = 2.0 * plane - p.z();
        bool clear = true;
        for (const Eigen::Vector3d& s : sensor_mm) clear = clear && (s - mp).norm() > 1e-3;
        if (!clear) continue;
        Eigen::Vector3d m, b0;
        double chi2 = 0.0;
        if (!linear_solve(mp, &m, &b0, &chi2)) continue;
        make_seed(mp, m, b0);
        if (refine(frame, &have, fits, &scratch)) return true;
      }
    }
    return have && acceptable(cold_best);
  }

  void remember(const DipoleFitResult& r, const FieldFrame& frame, bool continuing) {
    state = r.state();
    have_state = true;
    if (!continuing) history = 0;
    if (history == 2) {
      prev_position[0] = prev_position[1];
      prev_time[0] = prev_time[1];
      prev_sequence[0] = prev_sequence[1];
      history = 1;
    }
    const auto h = static_cast<std::size_t>(history);
    prev_position[h] = r.dipoles[0].position;
    prev_time[h] = frame.time;
    prev_sequence[h] = frame.sequence;
    ++history;
  }

  void drop() {
    have_state = false;
    history = 0;
  }

  // The warm-start seed, with the motion filter's or the constant-velocity prediction when on and possible.
  bool predict(const FieldFrame& frame) {
    seed = state;
    if (motion.enabled()) return motion.predict(frame.time, frame.sequence, &seed.dipoles[0]);
    if (!options.predict_velocity || history < 2) return false;
    const double dt01 = prev_time[1] - prev_time[0];
    const double dt12 = frame.time - prev_time[1];
    double ratio = 0.0;
    if (dt01 > 0 && dt12 > 0 && std::isfinite(dt01) && std::isfinite(dt12)) {
      ratio = dt12 / dt01;
    } else if (prev_sequence[1] > prev_sequence[0] && frame.sequence > prev_sequence[1]) {
      ratio = static_cast<double>(frame.sequence - prev_sequence[1]) /
              static_cast<double>(prev_sequence[1] - prev_sequence[0]);
    } else {
      ratio = 1.0;
    }
    ratio = std::min(ratio, 10.0);
    seed.dipoles[0].position = prev_position[1] + ratio * (prev_position[1] - prev_position[0]);
    return true;
  }

  void set_background_pose(const Eigen::Vector3d& b0, double chi2, int dof) {
    DipoleFitResult& r = pose.fit;
    r.termination = FitTermination::kConverged;
    r.num_dipoles = 0;
    r.background = b0;
    r.chi2 = chi2;
    r.num_residuals = 3 * used_count;
    r.num_parameters = r.num_residuals - dof;
    r.dof = dof;
    r.chi2_per_dof = dof > 0 ? chi2 / dof : kNaN;
    r.iterations = 0;
    r.initial_chi2 = chi2;
    r.residual_rms = kNaN;
    r.covariance.resize(0, 0);
  }

  const Pose& update(const FieldFrame& frame) {
    ++counters.frames;
    pose.sequence = frame.sequence;
    pose.time = frame.time;
    pose.cold_start = false;
    pose.predicted = false;
    pose.fits = 0;
    pose.background_only_chi2_per_dof = kNaN;
    if (!load(frame)) {
      pose.status = TrackStatus::kInvalidFrame;
      motion_miss(frame);
      pose.fit.termination = FitTermination::kInvalidInput;
      pose.fit.num_dipoles = 0;
      ++counters.invalid;
      return pose;
    }
    Eigen::Vector3d b0;
    int bg_dof = 0;
    const double bg_chi2 = background_only(&b0, &bg_dof);
    pose.background_only_chi2_per_dof = bg_dof > 0 ? bg_chi2 / bg_dof : kNaN;
    if (bg_dof > 0 && bg_chi2 / bg_dof <= thr(bg_dof)) {
      set_background_pose(b0, bg_chi2, bg_dof);
      pose.status = TrackStatus::kMagnetAbsent;
      ++counters.absent;
      drop();
      motion_miss(frame);
      return pose;
    }
    if (have_state) {
      ++counters.warm_fits;
      pose.predicted = predict(frame);
      fit.fit(frame, seed, &pose.fit);
      ++pose.fits;
      bool good = acceptable(pose.fit);
      if (!good && pose.predicted) {
        seed = state;
        fit.fit(frame, seed, &scratch);
        ++pose.fits;
        if (better(scratch, pose.fit)) pose.fit = scratch;
        good = acceptable(pose.fit);
      }
      if (good) return finish_good(frame, TrackStatus::kTracking);
    }
    pose.cold_start = true;
    ++counters.cold_starts;
    const bool warm_tried = pose.fits > 0;
    const bool good = run_cold(frame, &pose.fits);
    if (!warm_tried || better(cold_best, pose.fit)) pose.fit = cold_best;
    if (good) return finish_good(frame, TrackStatus::kReacquired);
    pose.status = TrackStatus::kLost;
    ++counters.losses;
    drop();
    motion_miss(frame);
    return pose;
  }

  // The motion filter's part of a frame without an accepted fit.
  void motion_miss(const FieldFrame& frame) {
    if (!motion.enabled()) return;
    motion.miss(frame.time, frame.sequence);
    pose.motion = motion.estimate();
    pose.smoothed = motion.smoothed();
  }

  const Pose& finish_good(const FieldFrame& frame, TrackStatus status) {
    if (pose.fit.dipoles[0].moment_magnitude < options.min_moment) {
      pose.status = TrackStatus::kMagnetAbsent;
      ++counters.absent;
      drop();
      motion_miss(frame);
      return pose;
    }
    pose.status = status;
    if (status == TrackStatus::kTracking) ++counters.tracked; else ++counters.reacquired;
    remember(pose.fit, frame, status == TrackStatus::kTracking);
    if (motion.enabled()) {
      pose.motion = motion.update(pose.fit, frame.time, frame.sequence);
      pose.smoothed = motion.smoothed();
    }
    return pose;
  }
};

Tracker::Tracker(SensorArray array, TrackerOptions options)
    : impl_(std::make_unique<Impl>(std::move(array), std::move(options))) {}
Tracker::~Tracker() = default;
Tracker::Tracker(Tracker&&) noexcept = default;
Tracker& Tracker::operator=(Tracker&&) noexcept = default;

const Pose& Tracker::update(const FieldFrame& frame) noexcept { return impl_->update(frame); }

void Tracker::reset() {
  impl_->drop();
  impl_->motion.reset();
}

bool Tracker::cold_start(const FieldFrame& frame, DipoleFitResult* result) {
  if (!impl_->load(frame)) {
    result->termination = FitTermination::kInvalidInput;
    return false;
  }
  int fits = 0;
  const bool good = impl_->run_cold(frame, &fits);
  *result = impl_->cold_best;
  return good;
}

int Tracker::grid_minima(const FieldFrame& frame, int max_count, DipoleState* seeds) {
  Impl& m = *impl_;
  if (max_count < 1 || !m.load(frame)) return 0;
  m.choose_blocks(true);
  m.grid_residuals();
  m.collect_minima();
  const std::size_t n = std::min(m.minima.size(), static_cast<std::size_t>(max_count));
  std::partial_sort(m.minima.begin(), m.minima.begin() + static_cast<std::ptrdiff_t>(n), m.minima.end());
  for (std::size_t c = 0; c < n; ++c) {
    m.grid_seed(static_cast<std::size_t>(m.minima[c].second));
    seeds[c] = m.seed;
  }
  return static_cast<int>(n);
}

const Pose& Tracker::pose() const { return impl_->pose; }
bool Tracker::tracking() const { return impl_->have_state; }
const TrackerCounters& Tracker::counters() const { return impl_->counters; }
double Tracker::chi2_per_dof_threshold(int dof) const { return impl_->thr(dof); }
std::size_t Tracker::grid_points() const { return impl_->usable_points; }
DipoleFit& Tracker::fit() { return impl_->fit; }
MotionFilter& Tracker::motion_filter() { return impl_->motion; }
const MotionFilter& Tracker::motion_filter() const { return impl_->motion; }
const TrackerOptions& Tracker::options() const { return impl_->options; }
const SensorArray& Tracker::array() const { return impl_->fit.array(); }

}  // namespace magtrack
