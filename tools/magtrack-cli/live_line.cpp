#include "live_line.hpp"

#include <fmt/format.h>

#include <cstdio>
#include <string>

#include <magtrack/pose_output.hpp>

namespace magtrack::cli {

void LiveLine::update_rate(std::uint64_t frames_done) {
  const auto now = std::chrono::steady_clock::now();
  const double dt = std::chrono::duration<double>(now - last_).count();
  const double instant = dt > 0.0 ? static_cast<double>(frames_done - frames_at_last_) / dt : 0.0;
  rate_ = rate_ == 0.0 ? instant : 0.7 * rate_ + 0.3 * instant;  // smooths the decoder's chunk bursts
  last_ = now;
  frames_at_last_ = frames_done;
}

void LiveLine::show(std::uint64_t frames_done, const MultiPose& pose, double fit_us, std::uint64_t drops,
                    const char* alert) {
  update_rate(frames_done);
  std::string magnets;
  for (int i = 0; i < 2; ++i) {
    const MagnetTrack& m = pose.magnets[static_cast<std::size_t>(i)];
    if (m.ok())
      magnets += fmt::format("  m{} ({:7.2f} {:7.2f} {:7.2f}) mm", i + 1, m.estimate.position.x() * 1e3,
                             m.estimate.position.y() * 1e3, m.estimate.position.z() * 1e3);
    else
      magnets += fmt::format("  m{} {}", i + 1, status_name(m.status));
  }
  fmt::print(stderr, "\r\033[K{:7.1f} fr/s  {} magnets{}  res {:.3f} uT  fit {:6.1f} us  drops {}  {}{}{}", rate_,
             pose.num_magnets, magnets, pose.fit.residual_rms * 1e6, fit_us, drops, status_name(pose.status),
             alert != nullptr ? "  " : "", alert != nullptr ? alert : "");
  std::fflush(stderr);
  shown_ = true;
}

void LiveLine::show(std::uint64_t frames_done, const Pose& pose, double fit_us, std::uint64_t drops,
                    const char* alert) {
  update_rate(frames_done);
  const DipoleFitResult& r = pose.fit;
  const DipoleEstimate& d = r.dipoles[0];
  fmt::print(stderr,
             "\r\033[K{:7.1f} fr/s  pos ({:7.2f} {:7.2f} {:7.2f}) mm  |m| {:.3e} A m^2  B0 {:5.1f} uT  "
             "res {:.3f} uT  fit {:6.1f} us  drops {}  {}{}{}",
             rate_, d.position.x() * 1e3, d.position.y() * 1e3, d.position.z() * 1e3, d.moment_magnitude,
             r.background.norm() * 1e6, r.residual_rms * 1e6, fit_us, drops, status_name(pose.status),
             alert != nullptr ? "  " : "", alert != nullptr ? alert : "");
  std::fflush(stderr);
  shown_ = true;
}

void LiveLine::clear() {
  if (shown_) fmt::print(stderr, "\r\033[K");
  shown_ = false;
}

}  // namespace magtrack::cli

namespace magtrack::cli {

void SilenceWarner::on_silence(double /*silent_s*/) {
  if (quiet_) return;
  if (live_ != nullptr) live_->clear();
  if (progress_ != nullptr) progress_->clear();
  fmt::print(stderr, "magtrack-cli: warning: no data from {} for {:g} s (--timeout-ms; is it still streaming?)\n",
             source_, threshold_ms_ * 1e-3);
}

void SilenceWarner::on_resumed(double silent_s) {
  if (quiet_) return;
  if (live_ != nullptr) live_->clear();
  if (progress_ != nullptr) progress_->clear();
  fmt::print(stderr, "magtrack-cli: data from {} again after {:.1f} s of silence\n", source_, silent_s);
}

void SilenceWarner::print_summary(const Session& s) {
  const SessionCounters& c = s.counters();
  if (c.silences == 0) return;
  fmt::print(stderr, "  silence   {} silent spell{} (no byte for --timeout-ms or longer), longest {:.1f} s\n", c.silences,
             c.silences == 1 ? "" : "s", c.longest_silence_s);
}

}  // namespace magtrack::cli
