// Calibration speed: the whole K = 8, N = 2000 calibration (both stages, quality, consistency) on one
// core (issue 4 target: <= 30 ms). Release build; quote medians of repetitions, e.g.
//   build/release/bench/calibration_bench --benchmark_repetitions=10 --benchmark_report_aggregates_only=true
#include <benchmark/benchmark.h>
#include <magtrack/calibration.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/sim_device.hpp>

#include <Eigen/Geometry>

#include <cstddef>

namespace {
using namespace magtrack;

CalibrationSet synthetic_set(std::size_t n, std::uint64_t seed) {
  const sim::SyntheticArray a = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), seed);
  return sim::attitude_calibration_set(a, n, seed + 1);
}

void run(benchmark::State& st, CalibrationOptions o) {
  const CalibrationSet set = synthetic_set(static_cast<std::size_t>(st.range(0)), 3);
  o.field_magnitude_ut = sim::kDefaultEarthField.norm() * 1e6;
  int iterations = 0;
  for (auto _ : st) {
    Calibration c = calibrate(set, o);
    iterations = 0;
    for (const auto& s : c.sensors) iterations += s.iterations;
    benchmark::DoNotOptimize(c);
  }
  st.counters["ceres_iterations"] = iterations;  // both stages, all sensors
}

void BM_Calibrate(benchmark::State& st) { run(st, {}); }
void BM_CalibrateGeometric(benchmark::State& st) {
  CalibrationOptions o;
  o.residual = CalibrationResidual::kGeometric;
  run(st, o);
}
void BM_CalibrateCauchy(benchmark::State& st) {
  CalibrationOptions o;
  o.loss = RobustLoss::kCauchy;
  run(st, o);
}
void BM_CalibrateGeometricCauchy(benchmark::State& st) {
  CalibrationOptions o;
  o.residual = CalibrationResidual::kGeometric;
  o.loss = RobustLoss::kCauchy;
  run(st, o);
}

}  // namespace

BENCHMARK(BM_Calibrate)->Arg(2000)->Arg(500)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_CalibrateGeometric)->Arg(2000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_CalibrateCauchy)->Arg(2000)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_CalibrateGeometricCauchy)->Arg(2000)->Unit(benchmark::kMillisecond);
