// fit_frames: fits frames given in a text file with DipoleFit, warm-started frame to frame, and writes
// one line per fit (position, moment, B0 in SI, fit time in ns). Used by bench/compare_scipy.py so that
// both solvers see exactly the same data.
//
// Input:  line 1: K; next K lines: sensor x y z (m); then one line per frame: 3K field values (T);
//         the first frame line is preceded by a line with the 9 starting parameters (x y z mx my mz bx by bz).
// Output: x y z mx my mz bx by bz chi2 iterations converged fit_ns
#include <magtrack/dipole_fit.hpp>

#include <chrono>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <string>

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: fit_frames FRAMES.txt > results.txt\n";
    return 2;
  }
  std::ifstream in(argv[1]);
  if (!in) {
    std::cerr << "fit_frames: cannot open " << argv[1] << "\n";
    return 2;
  }
  std::size_t k = 0;
  in >> k;
  magtrack::SensorArray array;
  for (std::size_t i = 0; i < k; ++i) {
    magtrack::SensorPlacement s;
    s.id = static_cast<int>(i);
    in >> s.position.x() >> s.position.y() >> s.position.z();
    array.sensors.push_back(s);
  }
  magtrack::DipoleState state;
  in >> state.dipoles[0].position.x() >> state.dipoles[0].position.y() >> state.dipoles[0].position.z() >>
      state.dipoles[0].moment.x() >> state.dipoles[0].moment.y() >> state.dipoles[0].moment.z() >>
      state.background.x() >> state.background.y() >> state.background.z();
  if (!in) {
    std::cerr << "fit_frames: malformed header\n";
    return 2;
  }
  magtrack::DipoleFit fit(array, {});
  magtrack::FieldFrame frame(k);
  magtrack::DipoleFitResult r;
  for (;;) {
    for (std::size_t s = 0; s < k; ++s)
      for (int c = 0; c < 3; ++c) in >> frame.field(c, static_cast<Eigen::Index>(s));
    if (!in) break;
    const auto t0 = std::chrono::steady_clock::now();
    const bool ok = fit.fit(frame, state, &r);
    const auto t1 = std::chrono::steady_clock::now();
    if (ok) state = r.state();
    const auto& d = r.dipoles[0];
    std::printf("%.12e %.12e %.12e %.12e %.12e %.12e %.12e %.12e %.12e %.6e %d %d %lld\n", d.position.x(),
                d.position.y(), d.position.z(), d.moment.x(), d.moment.y(), d.moment.z(), r.background.x(),
                r.background.y(), r.background.z(), r.chi2, r.iterations, ok ? 1 : 0,
                static_cast<long long>(std::chrono::duration_cast<std::chrono::nanoseconds>(t1 - t0).count()));
  }
  return 0;
}
