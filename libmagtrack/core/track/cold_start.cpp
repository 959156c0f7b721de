#include "magtrack/cold_start.hpp"

#include <Eigen/Dense>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <iterator>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "magtrack/error.hpp"
#include "track/grid_projection.hpp"
#include "track/track_common.hpp"

namespace magtrack {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
using track_detail::kMicro;
using track_detail::kMilli;
using track_detail::kMm;
using track_detail::ProjectionPanels;

}  // namespace

struct ColdStart::Impl {
  TrackerOptions options;
  DipoleFit fit;
  std::size_t k = 0;  // sensors
  track_detail::FitAcceptance acceptance;
  track_detail::WeightedReadings readings;  // the frame being searched (weights fixed)

  // Per sensor, fixed: position (mm); the distinct sensor planes (mm), for the mirror seeds.
  std::vector<Eigen::Vector3d> sensor_mm;
  std::vector<double> sensor_planes_mm;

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
  ProjectionPanels grid_panels;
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
  ProjectionPanels coarse_panels;
  std::vector<double> coarse_z2;
  std::vector<std::uint8_t> block_active;  // per block: searched on this frame (choose_blocks)
  std::vector<double> sensor_deviation;    // per sensor, scratch of choose_blocks (uT)

  // Per search: the best attempt (the caller's result), scratch results and the seed.
  DipoleFitResult* best_attempt = nullptr;
  DipoleFitResult scratch;
  DipoleFitResult round_results[8];
  DipoleState seed;

  Impl(SensorArray array, const TrackerOptions& o)
      : options(o), fit(std::move(array), options.fit) {
    std::string why;
    const SensorArray& a = fit.array();
    k = a.size();
    if (!options.IsValid(k, &why)) throw Error("TrackerOptions: " + why);
    acceptance = track_detail::FitAcceptance(options, k);
    readings = track_detail::WeightedReadings(a, options.fit);
    for (std::size_t i = 0; i < k; ++i) {
      sensor_mm.push_back(a.sensors[i].position * kMm);
      const double z = sensor_mm.back().z();
      bool seen = false;
      for (double p : sensor_planes_mm) seen = seen || std::abs(p - z) < 1e-6;
      if (!seen && sensor_planes_mm.size() < 4) sensor_planes_mm.push_back(z);
    }
    build_grid();
    grid_chi2.assign(grid_mm.size(), kInf);
    block_active.assign(blocks.size(), 1);
    precompute_projection();
    make_coarse_lattice();
    sensor_deviation.assign(k, kInf);
    minima.reserve(grid_mm.size());
  }

  // The main grid over the working volume, then the near-field blocks: a finer grid in the cube of
  // +-near_sensor_radius around each sensor, clipped to the working volume (the field, and so the
  // residual landscape, varies fastest there).
  void build_grid() {
    const Eigen::Vector3d lo = options.volume_min * kMm, hi = options.volume_max * kMm;
    add_block(lo, hi, options.grid_spacing * kMm);
    if (!(options.near_sensor_radius > 0 && options.near_sensor_spacing > 0)) return;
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
      if (readings.s[i] > 0) act.push_back(static_cast<int>(i));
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
    constexpr int kLanes = ProjectionPanels::kLanes;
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
      const double sw = readings.s[static_cast<std::size_t>(act[u])];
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
      const double sw = readings.s[static_cast<std::size_t>(act[u])];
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
    coarse_z2.assign(static_cast<std::size_t>(coarse_panels.panels() * ProjectionPanels::kLanes), 0.0);
  }

  // Loads the readings into proj_b, proj_c and proj_mean and returns c(b) (see proj_points); false (and
  // no load) when the precomputed projection does not apply to the frame (not every weighted sensor
  // valid).
  bool load_projection(double* c) {
    if (grid_panels.empty() || readings.count != active_sensors) return false;
    const Eigen::Vector3d bfix(fixed_background_uT(0), fixed_background_uT(1), fixed_background_uT(2));
    double bb = 0.0, s_sum = 0.0;
    Eigen::Vector3d sb = Eigen::Vector3d::Zero();
    for (int u = 0; u < readings.count; ++u) {
      const auto uu = static_cast<std::size_t>(u);
      const double sw = readings.s[static_cast<std::size_t>(readings.used[uu])];
      const Eigen::Vector3d b = readings.b[uu] - bfix;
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
    return refine(frame, have, fits, *have ? &scratch : best_attempt);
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
    return refine(frame, have, fits, *have ? &scratch : best_attempt);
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
    const double expected = acceptance.expected_magnitude();
    if (all_blocks || !(expected > 0) || readings.count == 0) return false;
    Eigen::Vector3d ref = Eigen::Vector3d::Zero();
    if (background_fixed()) {
      ref = Eigen::Vector3d(fixed_background_uT(0), fixed_background_uT(1), fixed_background_uT(2));
    } else {
      for (int u = 0; u < readings.count; ++u) ref += readings.b[static_cast<std::size_t>(u)];
      ref /= readings.count;
    }
    std::fill(sensor_deviation.begin(), sensor_deviation.end(), kInf);  // not used this frame: search
    for (int u = 0; u < readings.count; ++u)
      sensor_deviation[static_cast<std::size_t>(readings.used[static_cast<std::size_t>(u)])] =
          (readings.b[static_cast<std::size_t>(u)] - ref).norm();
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
      constexpr int kLanes = ProjectionPanels::kLanes;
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

  double fixed_background_uT(int axis) const {
    return options.fit.background_model == BackgroundModel::kFixed ? options.fit.background_vector[axis] * kMicro : 0.0;
  }
  bool background_fixed() const { return options.fit.background_model == BackgroundModel::kFixed; }

  // Linear stage at position p (mm): m (mA m^2), B0 (uT), chi2. False when singular.
  bool linear_solve(const Eigen::Vector3d& p, Eigen::Vector3d* m, Eigen::Vector3d* b0, double* chi2) const {
    Eigen::Matrix3d mm = Eigen::Matrix3d::Zero();  // sum s D D
    Eigen::Matrix3d pm = Eigen::Matrix3d::Zero();  // sum s D
    Eigen::Vector3d q = Eigen::Vector3d::Zero();   // sum s D b
    Eigen::Vector3d sb = Eigen::Vector3d::Zero();  // sum s b
    double s_sum = 0.0, bb = 0.0;
    const Eigen::Vector3d bfix(fixed_background_uT(0), fixed_background_uT(1), fixed_background_uT(2));
    for (int u = 0; u < readings.count; ++u) {
      const auto uu = static_cast<std::size_t>(u);
      const auto si = static_cast<std::size_t>(readings.used[uu]);
      const double s = readings.s[si];
      const Eigen::Vector3d d = sensor_mm[si] - p;
      const double inv_r2 = 1.0 / d.squaredNorm();
      const double inv_r = std::sqrt(inv_r2);
      const double inv_r3 = inv_r * inv_r2;
      const double inv_r5 = inv_r3 * inv_r2;
      Eigen::Matrix3d dm;
      dm.noalias() = (3.0 * kScaledFieldConstant * inv_r5) * (d * d.transpose());
      dm.diagonal().array() -= kScaledFieldConstant * inv_r3;
      const Eigen::Vector3d b = readings.b[uu] - bfix;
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

  void make_seed(const Eigen::Vector3d& p_mm, const Eigen::Vector3d& m_mA, const Eigen::Vector3d& b0_uT) {
    seed.num_dipoles = 1;
    seed.dipoles[0].position = p_mm / kMm;
    Eigen::Vector3d m = m_mA / kMilli;
    const double expected = acceptance.expected_magnitude();
    const double norm = m.norm();
    if (expected > 0 && norm > 0) m *= expected / norm;
    if (!(norm > 0)) m = Eigen::Vector3d(0.0, 0.0, expected > 0 ? expected : 1e-3);
    seed.dipoles[0].moment = m;
    seed.background = b0_uT / kMicro;
  }

  // Refines the current seed; keeps the best in best_attempt-> Returns the fit's acceptability. `out` may be
  // best_attempt itself when there is no best yet (no copy).
  bool refine(const FieldFrame& frame, bool* have, int* fits, DipoleFitResult* out) {
    fit.fit(frame, seed, out);
    ++*fits;
    if (!*have || acceptance.better(*out, *best_attempt)) {
      if (out != best_attempt) *best_attempt = *out;
      *have = true;
    }
    return acceptance.acceptable(*out);
  }

  // The cold start on the loaded frame; the best attempt in best_attempt-> True when acceptable. First over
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
    for (int again = 0; again < 2 && have && best_attempt->num_dipoles == 1 && best_attempt->dipoles[0].position.allFinite();
         ++again) {
      seed = best_attempt->state();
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
    return have && acceptance.acceptable(*best_attempt);
  }
  // Loads `frame`; false when it cannot be fitted.
  bool load(const FieldFrame& frame) {
    projection_loaded = false;
    return readings.load(frame, options.fit.num_parameters());
  }
};

ColdStart::ColdStart(SensorArray array, const TrackerOptions& options)
    : impl_(std::make_unique<Impl>(std::move(array), options)) {}
ColdStart::~ColdStart() = default;
ColdStart::ColdStart(ColdStart&&) noexcept = default;
ColdStart& ColdStart::operator=(ColdStart&&) noexcept = default;

bool ColdStart::search(const FieldFrame& frame, DipoleFitResult* best, int* fits) noexcept {
  Impl& m = *impl_;
  if (!m.load(frame)) {
    best->termination = FitTermination::kInvalidInput;
    best->num_dipoles = 0;
    return false;
  }
  // Invalid until a seed is refined (a frame whose grid yields no seed leaves no attempt).
  best->termination = FitTermination::kInvalidInput;
  best->num_dipoles = 0;
  int count = 0;
  m.best_attempt = best;
  const bool good = m.run_cold(frame, &count);
  m.best_attempt = nullptr;
  if (fits != nullptr) *fits += count;
  return good;
}

int ColdStart::grid_minima(const FieldFrame& frame, int max_count, DipoleState* seeds) noexcept {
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

bool ColdStart::acceptable(const DipoleFitResult& fit) const { return impl_->acceptance.acceptable(fit); }
double ColdStart::chi2_per_dof_threshold(int dof) const { return impl_->acceptance.threshold(dof); }
std::size_t ColdStart::grid_points() const { return impl_->usable_points; }
DipoleFit& ColdStart::fit() { return impl_->fit; }
const SensorArray& ColdStart::array() const { return impl_->fit.array(); }
const TrackerOptions& ColdStart::options() const { return impl_->options; }

}  // namespace magtrack
