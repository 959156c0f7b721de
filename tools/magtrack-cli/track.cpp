#include "track.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <deque>
#include <memory>
#include <thread>
#include <unistd.h>
#include <vector>

#include <magtrack/error.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/geometry.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/tracker.hpp>
#include <magtrack/wire.hpp>

#include "exact_calibration.hpp"

namespace magtrack::cli {
namespace {

constexpr double kRadToDeg = 57.29577951308232;

volatile std::sig_atomic_t g_stop = 0;
extern "C" void on_sigint(int) { g_stop = 1; }

// Independent seeds for the separate random streams of one run (splitmix64 of seed and stream number).
std::uint64_t derive_seed(std::uint64_t seed, std::uint64_t stream) {
  std::uint64_t z = seed + 0x9E3779B97F4A7C15ull * (stream + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

sim::Scene make_scene(const std::string& name) {
  if (name == "circle") return sim::Scene::paper_circle();
  if (name == "rotating") return sim::Scene::paper_rotating();
  if (name == "zsweep") return sim::Scene::paper_z_sweep();
  if (name == "static") {
    // The magnet held still off the axis, tilted, in the default background.
    Dipole d;
    d.position = Eigen::Vector3d(5e-3, -4e-3, 30e-3);
    d.moment = Eigen::Vector3d(1.0, 0.5, 0.8).normalized() * sim::default_magnet_moment();
    sim::Scene s;
    s.magnets.push_back({sim::MagnetTrajectory::fixed(d), sim::MagnetShape::point_dipole()});
    s.background = sim::BackgroundField::constant();
    return s;
  }
  throw UsageError(fmt::format("--scene {}: unknown scene; use circle, static, zsweep or rotating", name));
}


// Nearest-rank quantile of an unsorted sample (copied).
double quantile(std::vector<double> v, double q) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const auto rank = static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size())));
  return v[std::clamp<std::size_t>(rank, 1, v.size()) - 1];
}

struct Truth {
  std::uint64_t sequence = 0;
  sim::SceneState state;
};

// The status column: "converged" for an accepted pose (Tracker's tracking or reacquired), else the
// Tracker's reason.
const char* status_name(TrackStatus s) {
  switch (s) {
    case TrackStatus::kTracking:
    case TrackStatus::kReacquired: return "converged";
    case TrackStatus::kLost: return "lost";
    case TrackStatus::kMagnetAbsent: return "magnet_absent";
    case TrackStatus::kInvalidFrame: return "invalid_frame";
  }
  return "unknown";
}

struct Stats {
  std::uint64_t rows = 0;
  double sq_error_sum = 0.0;  // mm^2, converged frames
  double crb_sum = 0.0;       // mm, converged frames with a bound
  std::uint64_t error_count = 0, crb_count = 0;
  std::uint64_t excluded_readings = 0;  // sensor readings marked invalid (saturated or missing)
  std::vector<double> fit_us;
};

class LiveLine {
 public:
  explicit LiveLine(bool enabled) : enabled_(enabled), last_(std::chrono::steady_clock::now()) {}
  bool due() {
    if (!enabled_) return false;
    const auto now = std::chrono::steady_clock::now();
    if (now - last_ < std::chrono::milliseconds(100)) return false;
    return true;
  }
  void show(std::uint64_t frames_done, const DipoleFitResult& r, const char* status, double fit_us,
            std::uint64_t drops) {
    const auto now = std::chrono::steady_clock::now();
    const double dt = std::chrono::duration<double>(now - last_).count();
    const double instant = dt > 0.0 ? static_cast<double>(frames_done - frames_at_last_) / dt : 0.0;
    rate_ = rate_ == 0.0 ? instant : 0.7 * rate_ + 0.3 * instant;  // smooths the decoder's chunk bursts
    const double rate = rate_;
    last_ = now;
    frames_at_last_ = frames_done;
    const DipoleEstimate& d = r.dipoles[0];
    fmt::print(stderr,
               "\r\033[K{:7.1f} fr/s  pos ({:7.2f} {:7.2f} {:7.2f}) mm  |m| {:.3e} A m^2  B0 {:5.1f} uT  "
               "res {:.3f} uT  fit {:6.1f} us  drops {}  {}",
               rate, d.position.x() * 1e3, d.position.y() * 1e3, d.position.z() * 1e3, d.moment_magnitude,
               r.background.norm() * 1e6, r.residual_rms * 1e6, fit_us, drops, status);
    std::fflush(stderr);
    shown_ = true;
  }
  void clear() {
    if (shown_) fmt::print(stderr, "\r\033[K");
    shown_ = false;
  }

 private:
  bool enabled_;
  bool shown_ = false;
  std::chrono::steady_clock::time_point last_;
  std::uint64_t frames_at_last_ = 0;
  double rate_ = 0.0;
};

}  // namespace

int run_track(const TrackConfig& cfg) {
  if (!cfg.simulate)
    throw UsageError("track: no device support yet; run 'magtrack-cli track --simulate' to track a simulated "
                     "magnet (device input arrives with the device/transport layer)");
  if (!(cfg.rate_hz > 0.0) || !std::isfinite(cfg.rate_hz))
    throw UsageError(fmt::format("--rate {}: must be a positive number of frames per second", cfg.rate_hz));
  if (!(cfg.noise_ut >= 0.0) || !std::isfinite(cfg.noise_ut))
    throw UsageError(fmt::format("--noise-uT {}: must be zero or a positive number", cfg.noise_ut));
  if (!(cfg.corrupt >= 0.0 && cfg.corrupt <= 1.0))
    throw UsageError(fmt::format("--corrupt {}: must be a probability in [0, 1]", cfg.corrupt));

  const SensorArray geometry = load_array(cfg.array_file);
  const std::size_t k = geometry.size();
  if (k > wire::kMaxSensors)
    throw UsageError(fmt::format("--array: {} sensors, the wire format carries at most {}", k, wire::kMaxSensors));
  sim::Scene scene = make_scene(cfg.scene);

  // The simulated device: random non-idealities from the seed, white noise from a derived seed.
  sim::SyntheticArray device = sim::SyntheticArray::with_random_errors(geometry, cfg.seed);
  device.noise_sigma = Eigen::Vector3d::Constant(cfg.noise_ut * 1e-6);
  sim::SyntheticStream stream(device, std::move(scene), derive_seed(cfg.seed, 1), cfg.rate_hz);
  const ExactCalibration calibration(stream.array());

  // Fit noise model: the sensor noise plus the quantisation step (1 LSB, uniform: LSB / sqrt 12).
  // Tracker: 9-parameter DipoleFit (one dipole, moment and background free), warm start, grid cold start
  // over the working volume above the array (TrackerOptions' default box: x, y +-25 mm, z 15..60 mm).
  TrackerOptions topt;
  const double lsb = 1.0 / device.lsb_per_tesla();
  topt.fit.noise_sigma = std::sqrt(std::pow(cfg.noise_ut * 1e-6, 2) + lsb * lsb / 12.0);
  topt.max_chi2_per_dof = cfg.max_chi2_dof;  // 0: the Tracker's chi-square quantile test
  std::string why;
  if (!topt.IsValid(geometry.size(), &why)) throw UsageError(fmt::format("tracker options: {}", why));
  Tracker tracker(geometry, topt);

  // The receiver: K and the sensor map are what the device would report on connect.
  DecoderOptions dopt;
  dopt.sensors = k;
  for (const SensorPlacement& s : geometry.sensors) dopt.sensor_map |= SensorMap{1} << static_cast<unsigned>(s.id);
  dopt.aligned_start = true;  // the simulated stream starts at a frame boundary
  FrameDecoder decoder(dopt);

  // Output.
  OutputFile output(cfg.output);
  std::FILE* out = output.get();
  const bool to_stdout = output.is_stdout();
  RowWriter writer(out, cfg.format, pose_columns(cfg.no_timing, cfg.truth));

  const bool live_ok = !cfg.quiet && isatty(STDERR_FILENO) != 0 && !(to_stdout && isatty(STDOUT_FILENO) != 0);
  LiveLine live(live_ok);

  Stats stats;
  std::deque<Truth> truths;
  FieldFrame field(k);
  DipoleFitResult bound;
  std::vector<double> values;
  values.reserve(writer.columns().size());
  const double nan = std::nan("");

  auto on_frame = [&](const RawFrame& raw) {
    stats.excluded_readings += k - calibration.apply(raw, &field);
    field.time = static_cast<double>(raw.sequence) / cfg.rate_hz;  // device time from the frame counter
    const auto t0 = std::chrono::steady_clock::now();
    const Pose& pose = tracker.update(field);
    const auto t1 = std::chrono::steady_clock::now();
    const double fit_us = std::chrono::duration<double, std::micro>(t1 - t0).count();

    while (!truths.empty() && truths.front().sequence < raw.sequence) truths.pop_front();
    const sim::SceneState* truth =
        (!truths.empty() && truths.front().sequence == raw.sequence) ? &truths.front().state : nullptr;

    const bool have_pose = pose.fit.num_dipoles >= 1 && pose.status != TrackStatus::kInvalidFrame;
    const DipoleFitResult& r = pose.fit;
    const DipoleEstimate& d = r.dipoles[0];
    if (pose.status != TrackStatus::kInvalidFrame) stats.fit_us.push_back(fit_us);

    double err_mm = nan, crb_mm = nan;
    DipoleState truth_state;
    if (truth != nullptr && !truth->dipoles.empty()) {
      truth_state.num_dipoles = 1;
      truth_state.dipoles[0] = truth->dipoles[0];
      truth_state.background = truth->background;
      if (tracker.fit().cramer_rao_bound(truth_state, &bound, field.valid))
        crb_mm = bound.dipoles[0].sigma_position.norm() * 1e3;
      if (have_pose) err_mm = (d.position - truth_state.dipoles[0].position).norm() * 1e3;
    }
    if (pose.ok() && std::isfinite(err_mm)) {
      stats.sq_error_sum += err_mm * err_mm;
      ++stats.error_count;
      if (std::isfinite(crb_mm)) {
        stats.crb_sum += crb_mm;
        ++stats.crb_count;
      }
    }

    values.clear();
    auto v = [&](double x) { values.push_back(have_pose ? x : nan); };  // dipole quantities
    auto w = [&](double x) { values.push_back(pose.status != TrackStatus::kInvalidFrame ? x : nan); };
    values.push_back(field.time);
    values.push_back(static_cast<double>(raw.sequence));
    for (int i = 0; i < 3; ++i) v(d.position(i) * 1e3);
    for (int i = 0; i < 3; ++i) v(d.moment(i));
    v(d.moment_magnitude);
    v(d.polar * kRadToDeg);
    v(d.azimuth * kRadToDeg);
    for (int i = 0; i < 3; ++i) w(r.background(i) * 1e6);
    w(r.residual_rms * 1e6);
    w(r.chi2_per_dof);
    for (int i = 0; i < 3; ++i) v(d.sigma_position(i) * 1e3);
    if (!cfg.no_timing) values.push_back(fit_us);
    if (cfg.truth) {
      const bool t = truth != nullptr && !truth->dipoles.empty();
      for (int i = 0; i < 3; ++i) values.push_back(t ? truth_state.dipoles[0].position(i) * 1e3 : nan);
      for (int i = 0; i < 3; ++i) values.push_back(t ? truth_state.dipoles[0].moment(i) : nan);
      for (int i = 0; i < 3; ++i) values.push_back(t ? truth_state.background(i) * 1e6 : nan);
      values.push_back(err_mm);
      values.push_back(crb_mm);
    }
    writer.write(values, status_name(pose.status));
    ++stats.rows;

    if (live.due()) {
      const DecoderCounters& c = decoder.counters();
      live.show(stats.rows, r, status_name(pose.status), fit_us, c.frames_rejected() + c.frames_missing);
    }
  };
  auto on_gap = [](const SequenceGap&) {};  // counted by the decoder; the next frame is fitted as usual

  // The byte stream, pushed through the decoder in chunks of 1..128 bytes (like USB packets and partial
  // reads); the decoder's output does not depend on the chunking.
  sim::Rng chunk_rng(derive_seed(cfg.seed, 2));
  sim::Rng corrupt_rng(derive_seed(cfg.seed, 3));
  auto next_chunk = [&] { return static_cast<std::size_t>(1 + chunk_rng.next_u64() % 128); };
  std::vector<std::uint8_t> pending;
  std::size_t chunk = next_chunk();
  std::array<std::uint8_t, wire::frame_size(wire::kMaxSensors)> bytes{};

  g_stop = 0;
  auto previous_handler = std::signal(SIGINT, on_sigint);
  const auto wall_start = std::chrono::steady_clock::now();
  for (std::uint64_t i = 0; (cfg.frames == 0 || i < cfg.frames) && g_stop == 0; ++i) {
    if (cfg.realtime)
      std::this_thread::sleep_until(wall_start + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                                     std::chrono::duration<double>(static_cast<double>(i) / cfg.rate_hz)));
    sim::SyntheticFrame f = stream.next();
    const RawFrame raw = sim::to_raw_frame(f, geometry);
    const std::size_t n = wire::encode_frame(raw.wire_seq, raw.counts.data(), raw.sensors, bytes.data(), bytes.size());
    if (n == 0) throw RuntimeFailure(fmt::format("frame {}: the wire encoder refused it (internal error)", i));
    if (cfg.corrupt > 0.0 && corrupt_rng.uniform() < cfg.corrupt) {
      const std::size_t at = static_cast<std::size_t>(corrupt_rng.next_u64() % (n - 1));  // never the terminator
      bytes[at] = static_cast<std::uint8_t>(bytes[at] ^ (1u << (corrupt_rng.next_u64() % 8)));
    }
    truths.push_back({f.sequence, std::move(f.state)});
    pending.insert(pending.end(), bytes.begin(), bytes.begin() + static_cast<std::ptrdiff_t>(n));
    std::size_t pos = 0;
    while (pending.size() - pos >= chunk) {
      decoder.feed(std::span<const std::uint8_t>(pending.data() + pos, chunk), on_frame, on_gap);
      pos += chunk;
      chunk = next_chunk();
    }
    pending.erase(pending.begin(), pending.begin() + static_cast<std::ptrdiff_t>(pos));
  }
  if (!pending.empty()) decoder.feed(std::span<const std::uint8_t>(pending), on_frame, on_gap);
  std::signal(SIGINT, previous_handler);
  live.clear();

  output.finish();

  if (!cfg.quiet) {
    const DecoderCounters& c = decoder.counters();
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
    const double rms = stats.error_count > 0 ? std::sqrt(stats.sq_error_sum / static_cast<double>(stats.error_count)) : nan;
    const double crb = stats.crb_count > 0 ? stats.crb_sum / static_cast<double>(stats.crb_count) : nan;
    fmt::print(stderr, "magtrack-cli track --simulate: scene {}, {} frames at {} Hz, array '{}' ({} sensors), seed {}, "
               "noise {} uT{}\n",
               cfg.scene, stats.rows, cfg.rate_hz, geometry.name, k, cfg.seed, cfg.noise_ut,
               g_stop != 0 ? " (interrupted)" : "");
    fmt::print(stderr, "  decoder   {} frames decoded, {} rejected ({} length, {} range, {} check), {} missing in {} gaps; "
               "{} bytes\n",
               c.frames_accepted, c.frames_rejected(), c.rejected_wrong_length, c.rejected_word_out_of_range,
               c.rejected_bad_check, c.frames_missing, c.gaps, c.bytes_fed);
    fmt::print(stderr, "  sensors   {} of {} sensor readings excluded (saturated or missing)\n", stats.excluded_readings,
               stats.rows * k);
    const TrackerCounters& tc = tracker.counters();
    fmt::print(stderr, "  fits      {} converged ({} warm, {} after a cold start), {} lost, {} magnet absent, {} invalid "
               "frames; {} cold starts, chi2/dof limit {}\n",
               tc.tracked + tc.reacquired, tc.tracked, tc.reacquired, tc.losses, tc.absent, tc.invalid, tc.cold_starts,
               cfg.max_chi2_dof > 0.0 ? fmt::format("{}", cfg.max_chi2_dof) : std::string("chi-square test"));
    fmt::print(stderr, "  position  RMS error {:.4f} mm vs the simulator's truth; mean Cramer-Rao bound {:.4f} mm "
               "(ratio {:.2f})\n",
               rms, crb, rms / crb);
    fmt::print(stderr, "  fit time  median {:.1f} us, p99 {:.1f} us ({:.2f} s wall)\n", quantile(stats.fit_us, 0.5),
               quantile(stats.fit_us, 0.99), wall);
    if (!to_stdout) fmt::print(stderr, "  output    {} rows -> {}\n", stats.rows, cfg.output);
  }
  return 0;
}

SensorArray load_array(const std::string& file) {
  if (file.empty()) return SensorArray::paper_3_plus_5();
  try {
    return SensorArray::load(file);
  } catch (const Error& e) {
    throw UsageError(fmt::format("--array: {}\n(the file format is described in docs/geometry.md; "
                                 "examples/paper-3x5.json is an example)",
                                 e.what()));
  }
}

}  // namespace magtrack::cli
