// The C++ side of bench/compare_nelder_mead.py (not a Google Benchmark): writes one synthetic calibration
// set (issue 4's: K = 8 on the paper's array, N readings at random attitudes in the 46.6 uT default field,
// noise 0.15 uT, offsets ~300 nT, gains +-3 %, non-orthogonality and mounting up to 3 deg) as a CSV of raw
// counts plus the exact truth, then times magtrack's calibrate() on it (CPU time, median of the repeats) and prints its errors, as JSON.
//
//   calibration_set --out-dir DIR [--readings 2000] [--seed 1000] [--repeats 20]
// writes DIR/counts.csv (docs/calibration.md columns) and DIR/truth.json; prints the JSON result on stdout.
#include <fmt/format.h>

#include <Eigen/Geometry>

#include <time.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <numbers>
#include <string>
#include <vector>

#include "magtrack/calibration.hpp"
#include "magtrack/calibration_file.hpp"
#include "magtrack/sim.hpp"
#include "magtrack/sim_device.hpp"

namespace {

using namespace magtrack;
constexpr double kDeg = std::numbers::pi / 180.0;

std::string mat_json(const Eigen::Matrix3d& m) {
  return fmt::format("[[{:.17g},{:.17g},{:.17g}],[{:.17g},{:.17g},{:.17g}],[{:.17g},{:.17g},{:.17g}]]", m(0, 0), m(0, 1),
                     m(0, 2), m(1, 0), m(1, 1), m(1, 2), m(2, 0), m(2, 1), m(2, 2));
}
std::string vec_json(const Eigen::Vector3d& v) { return fmt::format("[{:.17g},{:.17g},{:.17g}]", v(0), v(1), v(2)); }

}  // namespace

int main(int argc, char** argv) {
  std::string dir;
  std::size_t readings = 2000;
  std::uint64_t seed = 1000;
  int repeats = 20;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--out-dir") dir = argv[i + 1];
    else if (a == "--readings") readings = std::strtoul(argv[i + 1], nullptr, 10);
    else if (a == "--seed") seed = std::strtoull(argv[i + 1], nullptr, 10);
    else if (a == "--repeats") repeats = std::max(1, std::atoi(argv[i + 1]));
    else {
      std::fprintf(stderr, "calibration_set: unknown option %s\n", a.c_str());
      return 2;
    }
  }
  if (dir.empty() || readings < 100) {
    std::fprintf(stderr, "usage: calibration_set --out-dir DIR [--readings N>=100] [--seed S] [--repeats R]\n");
    return 2;
  }

  // The same devices as tests/slow/calibration_accuracy_test.cpp.
  sim::SensorErrorOptions eo;
  eo.non_orthogonality_max = 3.0 * kDeg;
  eo.mounting_max = 3.0 * kDeg;
  const sim::SyntheticArray a = sim::SyntheticArray::with_random_errors(SensorArray::paper_3_plus_5(), seed, eo);
  // No temperature (NaN): compare_nelder_mead.py reads counts.csv without a temperature comment line.
  const CalibrationSet set =
      sim::attitude_calibration_set(a, readings, seed * 7 + 1, std::numeric_limits<double>::quiet_NaN());
  const double b0_ut = sim::kDefaultEarthField.norm() * 1e6;

  std::ofstream(dir + "/counts.csv") << to_calibration_csv(set);
  {
    std::string t = fmt::format("{{\"b0_ut\": {:.17g}, \"lsb_per_ut\": {:.17g}, \"readings\": {}, \"seed\": {}, \"sensors\": [",
                                b0_ut, set.lsb_per_ut, readings, seed);
    for (std::size_t k = 0; k < a.size(); ++k)
      t += fmt::format("{}{{\"T\": {}, \"O\": {}, \"gain\": {}, \"non_orthogonality_deg\": {}, \"R_rel\": {}}}",
                       k == 0 ? "" : ", ", mat_json(a.T(k)), vec_json(a.O(k)), vec_json(a.errors[k].gain),
                       vec_json(a.errors[k].non_orthogonality / kDeg), mat_json(a.R(0).transpose() * a.R(k)));
    std::ofstream(dir + "/truth.json") << t << "]}\n";
  }

  CalibrationOptions o;
  o.field_magnitude_ut = b0_ut;
  std::vector<double> ms;
  Calibration cal;
  // CPU time of this process (what the Python side measures too): fair on a shared, busy machine.
  const auto cpu_ms = [] {
    timespec ts{};
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return static_cast<double>(ts.tv_sec) * 1e3 + static_cast<double>(ts.tv_nsec) * 1e-6;
  };
  for (int r = 0; r < repeats; ++r) {
    const double t0 = cpu_ms();
    cal = calibrate(set, o);
    ms.push_back(cpu_ms() - t0);
  }
  std::sort(ms.begin(), ms.end());
  double off = 0, gain = 0, non = 0, rot = 0;
  for (std::size_t k = 0; k < a.size(); ++k) {
    const SensorCalibration& c = cal.sensors[k];
    off = std::max(off, (a.T(k) * (c.offset - a.O(k))).cwiseAbs().maxCoeff() * 1e9);
    gain = std::max(gain, (c.gain - a.errors[k].gain).cwiseAbs().maxCoeff() * 100);
    non = std::max(non, (c.non_orthogonality_deg - a.errors[k].non_orthogonality / kDeg).cwiseAbs().maxCoeff());
    rot = std::max(rot, Eigen::AngleAxisd(c.R.transpose() * a.R(0).transpose() * a.R(k)).angle() / kDeg);
  }
  fmt::print("{{\"time_ms_median\": {:.4f}, \"repeats\": {}, \"accepted\": {}, \"offset_nT\": {:.4f}, \"gain_pct\": "
             "{:.5f}, \"nonorth_deg\": {:.5f}, \"rotation_deg\": {:.5f}}}\n",
             ms[ms.size() / 2], repeats, cal.accepted ? "true" : "false", off, gain, non, rot);
  return 0;
}
