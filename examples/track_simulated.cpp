// Track the simulated paper array with a Session: the magnet on the paper's 10 mm circle, 1000 frames.
// Run from the source root (it reads examples/paper-3x5.json).
#include <magtrack/magtrack.hpp>

#include <cstdio>

int main() {
  magtrack::SessionOptions options;
  options.simulation = magtrack::SimulationOptions{};  // scene "circle", seed 1, 0.15 uT noise, 100 Hz
  options.array_file = "examples/paper-3x5.json";
  magtrack::Session session(options);
  while (const magtrack::SessionFrame* f = session.next()) {
    const Eigen::Vector3d p = f->pose->fit.dipoles[0].position * 1e3;  // metres -> mm
    if (f->raw->sequence % 200 == 0)
      std::printf("frame %4llu  %-9s  x %7.3f  y %7.3f  z %7.3f mm\n", static_cast<unsigned long long>(f->raw->sequence),
                  magtrack::status_name(f->pose->status), p.x(), p.y(), p.z());
  }
  std::printf("%llu frames, %s\n", static_cast<unsigned long long>(session.counters().frames), session.end_message().c_str());
  return session.end() == magtrack::SessionEnd::kEndOfStream ? 0 : 1;
}
