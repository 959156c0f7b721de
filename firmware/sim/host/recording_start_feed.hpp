// The tumble scene as a person performs it: the board is turned from the moment its calibration
// recording starts. A feed that starts its scene (and its noise) afresh at the recording's start, so
// what a recording holds depends on the seed only, not on when the host's `record` arrived: the
// recording's samples fall at its start + k periods (the sampler's schedule restarts with it), and
// the feed sees the same scene time and draws the same noise at each of them, run after run.
#pragma once

#include <cstdint>
#include <utility>

#include "app/sampler.hpp"
#include "sim/host/host_board.hpp"

namespace magtrack::fw::sim {

template <typename Feed>
class RecordingStartFeed final : public SensorFeed {
 public:
  explicit RecordingStartFeed(Feed feed) : pristine_(feed), feed_(std::move(feed)) {}
  // The sampler whose recordings restart the scene (the board's; set once the board exists).
  void watch(const app::Sampler& sampler) { sampler_ = &sampler; }
  const Feed& feed() const { return feed_; }

  void update(std::uint32_t now_ms, drivers::ist8308::Range range, SimSensorBoard& board) override {
    const bool recording = sampler_ != nullptr && sampler_->recording();
    if (recording && !was_recording_) {  // the recording began in the last millisecond's tasks
      feed_ = pristine_;
      if (has_temperature_) feed_.set_temperature_c(temperature_c_);  // the board stays as warm as it is
      origin_ms_ = now_ms;
    }
    was_recording_ = recording;
    feed_.update(now_ms - origin_ms_, range, board);
  }
  void set_temperature_c(double temperature_c) override {
    has_temperature_ = true;
    temperature_c_ = temperature_c;
    feed_.set_temperature_c(temperature_c);
  }

 private:
  const Feed pristine_;  // the scene and noise as at power-up
  Feed feed_;
  const app::Sampler* sampler_ = nullptr;
  bool was_recording_ = false;
  std::uint32_t origin_ms_ = 0;
  bool has_temperature_ = false;
  double temperature_c_ = 0.0;
};

}  // namespace magtrack::fw::sim
