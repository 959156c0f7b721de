// Tracker speed on the paper's 3 + 5 array, noise 0.15 uT. Release build; quote medians of repetitions:
//   build/<dir>/bench/tracker_bench --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
//   BM_ColdStart_K8: Tracker::cold_start() on 256 random poses in the default working volume (cycled),
//                    issue 3's number (<= 200 us); the time is the mean over poses, the counters give
//                    the per-pose median and 90th percentile (pose_median_us, pose_p90_us).
//   BM_WarmUpdate: Tracker::update() on a slow circle (0.16 mm per frame), every frame kTracking; arg 0
//                  plain warm start, 1 predict_velocity, 2 the cv motion filter, 3 ca, 4 ca with a
//                  fixed-lag smoother of 10 frames.
//   BM_MultiWarmUpdate/2: MultiTracker::update() on the two-magnets scene (crossing paths, 100 Hz) on two
//                    2 x 4 boards at 15 mm, 16 mm apart (K = 16), every frame kTracking (issue 16:
//                    <= 6 us); /4: four magnets on 4 mm circles over two 4 x 4 boards (K = 32; <= 30 us).
//   BM_MultiColdStart_TwoMagnets_K32: MultiTracker::cold_start() on 64 random two-magnet poses over the
//                    two-magnets scene's array (two 4 x 4 boards).
#include <benchmark/benchmark.h>
#include <magtrack/cold_start.hpp>
#include <magtrack/multi_tracker.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/tracker.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>
#include <vector>

namespace {
using namespace magtrack;

constexpr double kSigma = 0.15e-6;

void add_noise(std::mt19937_64& rng, FieldFrame* f) {
  std::normal_distribution<double> n(0.0, kSigma);
  for (Eigen::Index k = 0; k < f->field.cols(); ++k)
    for (int i = 0; i < 3; ++i) f->field(i, k) += n(rng);
}

Eigen::Vector3d random_unit(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  return Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
}

void BM_ColdStart_K8(benchmark::State& st) {
  ColdStart cold(SensorArray::paper_3_plus_5(), TrackerOptions{});
  const TrackerOptions& o = cold.options();
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  constexpr int kPoses = 256;
  std::vector<FieldFrame> frames(kPoses, FieldFrame(8));
  for (auto& f : frames) {
    DipoleState s;
    s.dipoles[0].position = o.volume_min + (o.volume_max - o.volume_min).cwiseProduct(Eigen::Vector3d(u(rng), u(rng), u(rng)));
    s.dipoles[0].moment = 1.6e-3 * random_unit(rng);
    s.background = 48e-6 * random_unit(rng);
    cold.fit().predict(s, &f);
    add_noise(rng, &f);
  }
  DipoleFitResult r;
  std::size_t i = 0;
  long good = 0;
  std::vector<double> micros;
  micros.reserve(1 << 20);
  for (auto _ : st) {
    const auto t0 = std::chrono::steady_clock::now();
    good += cold.search(frames[i], &r) ? 1 : 0;
    benchmark::DoNotOptimize(r);
    if (micros.size() < micros.capacity())
      micros.push_back(std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count());
    i = (i + 1) % kPoses;
  }
  std::sort(micros.begin(), micros.end());
  if (!micros.empty()) {
    st.counters["pose_median_us"] = micros[micros.size() / 2];
    st.counters["pose_p90_us"] = micros[micros.size() * 9 / 10];
  }
  st.counters["acceptable"] = benchmark::Counter(static_cast<double>(good), benchmark::Counter::kAvgIterations);
  st.counters["grid_points"] = static_cast<double>(cold.grid_points());
}
BENCHMARK(BM_ColdStart_K8)->Unit(benchmark::kMicrosecond);

void BM_WarmUpdate(benchmark::State& st) {
  TrackerOptions o;
  o.predict_velocity = st.range(0) == 1;
  if (st.range(0) == 2) o.motion.model = MotionModel::kConstantVelocity;
  if (st.range(0) >= 3) o.motion.model = MotionModel::kConstantAcceleration;
  if (st.range(0) == 4) o.motion.smoother_lag = 10;
  Tracker tracker(SensorArray::paper_3_plus_5(), o);
  std::mt19937_64 rng(1);
  constexpr int kFrames = 512;
  std::vector<FieldFrame> frames(kFrames, FieldFrame(8));
  for (int i = 0; i < kFrames; ++i) {
    // a closed circle, so cycling the frames keeps the motion smooth
    const double a = 2.0 * M_PI * i / kFrames;
    DipoleState s;
    s.dipoles[0].position = Eigen::Vector3d(8e-3 * std::cos(a), 8e-3 * std::sin(a), 27e-3);
    s.dipoles[0].moment = 1.6e-3 * Eigen::Vector3d(std::cos(a), std::sin(a), 0.3).normalized();
    s.background = Eigen::Vector3d(20e-6, -5e-6, -43e-6);
    auto& f = frames[static_cast<std::size_t>(i)];
    tracker.fit().predict(s, &f);
    add_noise(rng, &f);
  }
  for (int i = 0; i < 8; ++i) tracker.update(frames[static_cast<std::size_t>(i)]);
  std::size_t i = 8;
  std::uint64_t seq = 8;
  for (auto _ : st) {
    frames[i].sequence = seq++;
    benchmark::DoNotOptimize(tracker.update(frames[i]));
    i = (i + 1) % kFrames;
  }
  const auto& c = tracker.counters();
  st.counters["cold_starts"] = static_cast<double>(c.cold_starts);
  st.counters["tracked_fraction"] = static_cast<double>(c.tracked) / static_cast<double>(c.frames);
}
BENCHMARK(BM_WarmUpdate)->Arg(0)->Arg(1)->Arg(2)->Arg(3)->Arg(4)->Unit(benchmark::kMicrosecond);

// Frames of `scene` at 100 Hz (noisy), one closed period of `frames` frames.
std::vector<FieldFrame> scene_frames(const DipoleFit& fit, const sim::Scene& scene, int frames, std::mt19937_64& rng) {
  std::vector<FieldFrame> out(static_cast<std::size_t>(frames), FieldFrame(fit.array().size()));
  for (int i = 0; i < frames; ++i) {
    const sim::SceneState st = scene.at(0.01 * i);
    DipoleState s;
    s.num_dipoles = static_cast<int>(st.dipoles.size());
    for (std::size_t j = 0; j < st.dipoles.size(); ++j) s.dipoles[j] = st.dipoles[j];
    s.background = st.background;
    auto& f = out[static_cast<std::size_t>(i)];
    fit.predict(s, &f);
    add_noise(rng, &f);
    f.time = 0.01 * i;
  }
  return out;
}

// Four magnets, each on its own 4 mm circle (period 10 s) over (+-11, +-11) mm, distinct moments.
sim::Scene four_magnets() {
  sim::Scene scene;
  for (int j = 0; j < 4; ++j) {
    const double x0 = j % 2 ? 11e-3 : -11e-3, y0 = j / 2 ? 11e-3 : -11e-3, z0 = 27e-3 + 2e-3 * j;
    const double sign = j % 2 ? -1.0 : 1.0;
    const Eigen::Vector3d u = Eigen::Vector3d(std::cos(j), std::sin(j), 0.5 * j - 0.7).normalized();
    scene.magnets.push_back({sim::MagnetTrajectory::custom([=](double t) {
                               const double a = sign * 2.0 * M_PI * t / 10.0;
                               return Dipole{Eigen::Vector3d(x0 + 4e-3 * std::cos(a), y0 + 4e-3 * std::sin(a), z0), 1.6e-3 * u};
                             }),
                             sim::MagnetShape::point_dipole()});
  }
  return scene;
}

void BM_MultiWarmUpdate(benchmark::State& st) {
  const int n = static_cast<int>(st.range(0));
  MultiTrackerOptions o;
  o.max_magnets = n;
  const SensorArray array = n == 2 ? SensorArray::grid(2, 4, 15e-3, 0.0, 2) : SensorArray::grid(4, 4, 15e-3, 0.0, 2);
  MultiTracker tracker(array, o);
  std::mt19937_64 rng(3);
  constexpr int kFrames = 1000;  // one period: cycling keeps the motion smooth
  const std::vector<FieldFrame> frames =
      scene_frames(tracker.fit(n), n == 2 ? sim::Scene::two_magnets() : four_magnets(), kFrames, rng);
  std::vector<FieldFrame> work = frames;
  for (int i = 0; i < 8; ++i) tracker.update(work[static_cast<std::size_t>(i)]);
  std::size_t i = 8;
  std::uint64_t seq = 8;
  long fits = 0;
  for (auto _ : st) {
    FieldFrame& f = work[i];
    f.sequence = seq;
    f.time = 0.01 * static_cast<double>(seq);
    ++seq;
    const MultiPose& p = tracker.update(f);
    fits += p.fits;
    benchmark::DoNotOptimize(p);
    i = (i + 1) % kFrames;
  }
  const MultiTrackerCounters& c = tracker.counters();
  st.counters["cold_starts"] = static_cast<double>(c.cold_starts);
  st.counters["tracked_fraction"] = static_cast<double>(c.tracked) / static_cast<double>(c.frames);
  st.counters["fits_per_frame"] = benchmark::Counter(static_cast<double>(fits), benchmark::Counter::kAvgIterations);
  st.counters["magnets"] = tracker.pose().num_magnets;
}
BENCHMARK(BM_MultiWarmUpdate)->Arg(2)->Arg(4)->Unit(benchmark::kMicrosecond);

void BM_MultiColdStart_TwoMagnets_K32(benchmark::State& st) {
  MultiTrackerOptions o;
  o.max_magnets = 2;
  MultiTracker tracker(SensorArray::grid(4, 4, 15e-3, 0.0, 2), o);
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  constexpr int kPoses = 64;
  std::vector<FieldFrame> frames(kPoses, FieldFrame(32));
  const TrackerOptions& t = o.tracker;
  for (auto& f : frames) {
    DipoleState s;
    s.num_dipoles = 2;
    do {
      for (auto& d : s.dipoles)
        d.position = t.volume_min + (t.volume_max - t.volume_min).cwiseProduct(Eigen::Vector3d(u(rng), u(rng), u(rng)));
    } while ((s.dipoles[0].position - s.dipoles[1].position).norm() < 10e-3);
    for (int j = 0; j < 2; ++j) s.dipoles[static_cast<std::size_t>(j)].moment = 1.6e-3 * random_unit(rng);
    s.background = 48e-6 * random_unit(rng);
    tracker.fit(2).predict(s, &f);
    add_noise(rng, &f);
  }
  DipoleFitResult r;
  std::size_t i = 0;
  long good = 0;
  for (auto _ : st) {
    good += tracker.cold_start(frames[i], &r) ? 1 : 0;
    benchmark::DoNotOptimize(r);
    i = (i + 1) % kPoses;
  }
  st.counters["accepted"] = benchmark::Counter(static_cast<double>(good), benchmark::Counter::kAvgIterations);
}
BENCHMARK(BM_MultiColdStart_TwoMagnets_K32)->Unit(benchmark::kMicrosecond);

}  // namespace
