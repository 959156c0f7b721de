// Fit speed: warm-started fits on synthetic frames, each started from the previous frame's result (the
// paper's tracking; no velocity prediction). Issue 3's numbers: BM_WarmFit9_K8 (the paper's 3 + 5 array)
// <= 2 us, BM_WarmFit9_K64 (8 x 8 grid, 8 mm pitch) <= 15 us, BM_WarmFit_TwoMagnets_K16 (4 x 4 grid,
// 15 mm pitch, 15 parameters) <= 20 us (issue 16: <= 6 us), BM_WarmFit_FourMagnets_K32 (two 4 x 4
// boards 16 mm apart, 27 parameters; issue 16: <= 30 us); all with the covariance. The magnets move 1 mm per frame (the
// paper's 10 mm circle in 0.1 rad steps) and their moments turn 0.1 rad per frame.
// Release build; quote medians of repetitions:
//   build/release/bench/fit_bench --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>
#include <magtrack/dipole_fit.hpp>

#include <random>
#include <vector>

namespace {
using namespace magtrack;

SensorArray grid_array(int n_side, double pitch) {
  SensorArray a;
  for (int i = 0; i < n_side * n_side; ++i)
    a.sensors.push_back({i, Eigen::Vector3d((i % n_side - (n_side - 1) / 2.0) * pitch,
                                            (i / n_side - (n_side - 1) / 2.0) * pitch, 0.0),
                         Eigen::Matrix3d::Identity()});
  return a;
}

// A slowly moving magnet (the paper's circle, 1 mm steps) and noisy frames of it; each fit is warm
// started from the previous result, as in tracking.
void run_warm(benchmark::State& st, const SensorArray& array, DipoleFitOptions o, const DipoleState& base,
              double step) {
  DipoleFit fit(array, o);
  constexpr int kFrames = 256;
  std::vector<FieldFrame> frames(kFrames, FieldFrame(array.size()));
  std::vector<DipoleState> truth(kFrames, base);
  std::mt19937_64 rng(1);
  std::normal_distribution<double> noise(0.0, 0.15e-6);
  for (int i = 0; i < kFrames; ++i) {
    const double a = step * i;
    for (int j = 0; j < base.num_dipoles; ++j) {
      auto& d = truth[static_cast<std::size_t>(i)].dipoles[static_cast<std::size_t>(j)];
      d.position += Eigen::Vector3d(10e-3 * std::cos(a) - 10e-3, 10e-3 * std::sin(a), 0.0);
      d.moment = d.moment.norm() * Eigen::Vector3d(std::cos(a), std::sin(a), 0.0);
    }
    fit.predict(truth[static_cast<std::size_t>(i)], &frames[static_cast<std::size_t>(i)]);
    for (Eigen::Index k = 0; k < frames[static_cast<std::size_t>(i)].field.cols(); ++k)
      for (int c = 0; c < 3; ++c) frames[static_cast<std::size_t>(i)].field(c, k) += noise(rng);
  }
  DipoleFitResult r;
  DipoleState guess = truth[0];
  std::size_t i = 0;
  long iterations = 0, failures = 0;
  for (auto _ : st) {
    const bool ok = fit.fit(frames[i], guess, &r);
    failures += ok ? 0 : 1;
    iterations += r.iterations;
    guess = ok ? r.state() : truth[(i + 1) % kFrames];
    i = (i + 1) % kFrames;
    if (i == 0) guess = truth[0];
    benchmark::DoNotOptimize(r);
  }
  st.counters["lm_iterations"] = benchmark::Counter(static_cast<double>(iterations), benchmark::Counter::kAvgIterations);
  st.counters["failures"] = static_cast<double>(failures);
}

DipoleState one_magnet() {
  DipoleState s;
  s.dipoles[0] = {Eigen::Vector3d(10e-3, 0.0, 26e-3), Eigen::Vector3d(1.6e-3, 0.0, 0.0)};
  s.background = Eigen::Vector3d(20e-6, -5e-6, -43e-6);
  return s;
}

void BM_WarmFit9_K8(benchmark::State& st) {
  run_warm(st, SensorArray::paper_3_plus_5(), DipoleFitOptions{}, one_magnet(), 0.1);
}
BENCHMARK(BM_WarmFit9_K8);

void BM_WarmFit9_K8_NoCovariance(benchmark::State& st) {
  DipoleFitOptions o;
  o.compute_covariance = false;
  run_warm(st, SensorArray::paper_3_plus_5(), o, one_magnet(), 0.1);
}
BENCHMARK(BM_WarmFit9_K8_NoCovariance);

void BM_WarmFit7_K8(benchmark::State& st) {
  DipoleFitOptions o;
  o.moment_model = MomentModel::kKnownMagnitude;
  o.moment_magnitude = 1.6e-3;
  o.background_model = BackgroundModel::kKnownMagnitude;
  o.background_magnitude = one_magnet().background.norm();
  run_warm(st, SensorArray::paper_3_plus_5(), o, one_magnet(), 0.1);
}
BENCHMARK(BM_WarmFit7_K8);

void BM_WarmFit9_Huber_K8(benchmark::State& st) {
  DipoleFitOptions o;
  o.loss = RobustLoss::kHuber;
  run_warm(st, SensorArray::paper_3_plus_5(), o, one_magnet(), 0.1);
}
BENCHMARK(BM_WarmFit9_Huber_K8);

// The paper's disc as a finite cylinder (closed form, LM on all 9 parameters), data from the same model.
void BM_WarmFit9_Cylinder_K8(benchmark::State& st) {
  DipoleFitOptions o;
  o.magnets = {MagnetModel::cylinder(2e-3, 0.5e-3)};
  run_warm(st, SensorArray::paper_3_plus_5(), o, one_magnet(), 0.1);
}
BENCHMARK(BM_WarmFit9_Cylinder_K8);

void BM_WarmFit9_K64(benchmark::State& st) {
  run_warm(st, grid_array(8, 8e-3), DipoleFitOptions{}, one_magnet(), 0.1);
}
BENCHMARK(BM_WarmFit9_K64);

void BM_WarmFit_TwoMagnets_K16(benchmark::State& st) {
  DipoleState s = one_magnet();
  s.num_dipoles = 2;
  s.dipoles[0].position = Eigen::Vector3d(-5e-3, 5e-3, 24e-3);
  s.dipoles[1] = {Eigen::Vector3d(25e-3, -5e-3, 26e-3), Eigen::Vector3d(0.0, 1.6e-3, 0.0)};
  DipoleFitOptions o;
  o.num_dipoles = 2;
  run_warm(st, grid_array(4, 15e-3), o, s, 0.1);
}
BENCHMARK(BM_WarmFit_TwoMagnets_K16);

// Issue 16: four magnets (27 parameters) over two 4 x 4 boards at 15 mm, 16 mm apart (K = 32), <= 30 us.
void BM_WarmFit_FourMagnets_K32(benchmark::State& st) {
  DipoleState s = one_magnet();
  s.num_dipoles = 4;
  for (int j = 0; j < 4; ++j)
    s.dipoles[static_cast<std::size_t>(j)] = {Eigen::Vector3d(j % 2 ? 16e-3 : -4e-3, j / 2 ? 11e-3 : -11e-3, 27e-3 + 2e-3 * j),
                                              Eigen::Vector3d(1.6e-3, 0.0, 0.0)};
  DipoleFitOptions o;
  o.num_dipoles = 4;
  run_warm(st, SensorArray::grid(4, 4, 15e-3, 0.0, 2), o, s, 0.1);
}
BENCHMARK(BM_WarmFit_FourMagnets_K32);

}  // namespace
