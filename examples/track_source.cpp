// Track any source given on the command line (a recording, a raw byte file, - for stdin, or a device:
// usb, tty:/dev/ttyACM0, tcp:HOST:PORT, sim:ARGS), printing one line per pose:
//   track_source SOURCE [FRAMES] [CALIBRATION.json]
// Exit code 0 when the source ended (or FRAMES poses were printed), 1 when it failed, 2 for bad input.
#include <magtrack/magtrack.hpp>

#include <cstdio>
#include <cstdlib>
#include <string>

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: track_source SOURCE [FRAMES] [CALIBRATION.json]\n");
    return 2;
  }
  magtrack::SessionOptions options;
  options.source = argv[1];
  if (argc > 2) options.max_frames = std::strtoull(argv[2], nullptr, 10);
  if (argc > 3) options.calibration_file = argv[3];
  try {
    magtrack::Session session(options);
    std::fprintf(stderr, "tracking %s; array %s; calibration: %s\n", session.source().spec.c_str(),
                 session.array().name.c_str(), session.calibration_origin().c_str());
    session.run([](const magtrack::SessionFrame& f) {
      const magtrack::DipoleEstimate& d = f.pose->fit.dipoles[0];
      std::printf("%.4f %s %.3f %.3f %.3f\n", f.time_s, magtrack::status_name(f.pose->status), d.position.x() * 1e3,
                  d.position.y() * 1e3, d.position.z() * 1e3);
    });
    std::fprintf(stderr, "%llu poses; %s\n", static_cast<unsigned long long>(session.counters().frames),
                 session.end_message().c_str());
    return session.end() == magtrack::SessionEnd::kSourceFailed ? 1 : 0;
  } catch (const magtrack::Error& e) {
    std::fprintf(stderr, "track_source: %s\n", e.what());
    return e.kind() == magtrack::ErrorKind::kUnavailable ? 1 : 2;
  }
}
