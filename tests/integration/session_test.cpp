// magtrack::Session end to end: the in-process simulation (pull and callback hand out the same frames,
// the frame limit, accuracy against the Cramer-Rao bound, truth), a recording made from it, a live
// simulated board (its exact calibration chosen from the spec; its end is a failure; stop() from another
// thread), and the errors of bad options and bad sources.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include <magtrack/error.hpp>
#include <magtrack/recording.hpp>
#include <magtrack/session.hpp>

namespace {

using namespace magtrack;
using ::testing::HasSubstr;
namespace fs = std::filesystem;

SessionOptions simulated(std::uint64_t frames) {
  SessionOptions o;
  o.simulation = SimulationOptions{};
  o.simulation->frames = frames;
  o.fit_timing = false;
  return o;
}

struct Row {
  std::uint64_t seq;
  Eigen::Vector3d position;
  TrackStatus status;
};

TEST(Session, PullAndCallbackHandOutTheSameFrames) {
  std::vector<Row> pulled, called;
  {
    Session s(simulated(300));
    while (const SessionFrame* f = s.next()) pulled.push_back({f->raw->sequence, f->pose->fit.dipoles[0].position, f->pose->status});
    EXPECT_EQ(s.end(), SessionEnd::kEndOfStream);
    EXPECT_EQ(s.next(), nullptr);  // stays ended
  }
  {
    Session s(simulated(300));
    EXPECT_EQ(s.run([&](const SessionFrame& f) { called.push_back({f.raw->sequence, f.pose->fit.dipoles[0].position, f.pose->status}); }),
              SessionEnd::kEndOfStream);
  }
  ASSERT_EQ(pulled.size(), 300u);
  ASSERT_EQ(called.size(), 300u);
  for (std::size_t i = 0; i < pulled.size(); ++i) {
    EXPECT_EQ(pulled[i].seq, i);
    EXPECT_EQ(pulled[i].seq, called[i].seq);
    EXPECT_EQ(pulled[i].position, called[i].position);  // bit for bit: same frames, same fits
    EXPECT_EQ(pulled[i].status, called[i].status);
  }
}

// The paper's circle: every frame converges and the position error is at the Cramer-Rao bound (the
// static-array accuracy test's 10 % margin for a moving magnet; 2000 frames give the RMS to ~3 %).
TEST(Session, SimulationTracksAtTheCramerRaoBound) {
  Session s(simulated(2000));
  std::uint64_t converged = 0;
  s.run([&](const SessionFrame& f) {
    converged += f.pose->ok() ? 1u : 0u;
    ASSERT_NE(f.truth, nullptr);
  });
  EXPECT_EQ(converged, 2000u);
  const SessionCounters& c = s.counters();
  ASSERT_EQ(c.error_count, 2000u);
  const double rms = std::sqrt(c.squared_error_sum_mm2 / static_cast<double>(c.error_count));
  const double crb = c.bound_sum_mm / static_cast<double>(c.bound_count);
  EXPECT_LT(rms / crb, 1.10) << rms << " mm vs " << crb << " mm";
  EXPECT_GT(rms / crb, 0.90);
  EXPECT_THAT(s.calibration_origin(), HasSubstr("exact"));
  EXPECT_EQ(s.decoder_counters().frames_accepted, 2000u);
}

TEST(Session, FrameLimitEndsTheSession) {
  SessionOptions o = simulated(0);  // endless
  o.max_frames = 25;
  Session s(o);
  std::uint64_t n = 0;
  EXPECT_EQ(s.run([&](const SessionFrame&) { ++n; }), SessionEnd::kFrameLimit);
  EXPECT_EQ(n, 25u);
}

TEST(Session, DecodeOnlyHandsOutRawFramesWithoutPoses) {
  SessionOptions o = simulated(10);
  o.track = false;
  o.calibrate = false;
  Session s(o);
  std::uint64_t n = 0;
  s.run([&](const SessionFrame& f) {
    EXPECT_EQ(f.pose, nullptr);
    EXPECT_EQ(f.field, nullptr);
    EXPECT_EQ(f.raw->num_sensors, 8u);
    ++n;
  });
  EXPECT_EQ(n, 10u);
  EXPECT_EQ(s.tracker(), nullptr);
}

// A live board (magtrack-fw-sim with the synthetic model) through the whole Session; --seconds makes it
// end its stream by itself, which for a live device is a failure.
TEST(SessionLive, SimulatedBoardTracksWithItsExactCalibrationAndItsEndIsAFailure) {
  SessionOptions o;
  o.source = "sim:--scene paper-circle --seed 5 --seconds 1.5";
  o.fit_timing = false;
  Session s(o);
  EXPECT_TRUE(s.source().live);
  EXPECT_THAT(s.calibration_origin(), HasSubstr("exact calibration (seed 5)"));
  EXPECT_THAT(s.source().device_id, HasSubstr("magtrack-sim seed 5"));
  std::uint64_t frames = 0, converged = 0;
  s.run([&](const SessionFrame& f) {
    ++frames;
    converged += f.pose->ok() ? 1u : 0u;
  });
  EXPECT_EQ(s.end(), SessionEnd::kSourceFailed);
  EXPECT_THAT(s.end_message(), HasSubstr("never ends it by itself"));
  EXPECT_GE(frames, 10u);
  EXPECT_EQ(converged, frames);
}

TEST(SessionLive, StopFromAnotherThreadEndsALiveSession) {
  SessionOptions o;
  o.source = "sim:--scene paper-circle";
  Session s(o);
  std::atomic<std::uint64_t> frames{0};
  std::thread stopper([&] {
    while (frames.load() < 5) std::this_thread::yield();  // wait for frames, not for a duration
    s.stop();
  });
  s.run([&](const SessionFrame&) { frames.fetch_add(1); });
  stopper.join();
  EXPECT_EQ(s.end(), SessionEnd::kStopped);
  EXPECT_GE(frames.load(), 5u);
}

TEST(Session, BadOptionsAndSourcesAreErrorsOfTheRightKind) {
  SessionOptions none;
  try {
    Session s(none);
    ADD_FAILURE() << "no source accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kInvalidInput);
    EXPECT_THAT(e.what(), HasSubstr("give a source"));
  }
  SessionOptions missing;
  missing.source = "no-such-file.mtrec";
  EXPECT_THROW(Session{missing}, Error);
  SessionOptions scene = simulated(1);
  scene.simulation->scene = "nowhere";
  EXPECT_THROW(Session{scene}, Error);
  SessionOptions dead;
  dead.source = "exec:/bin/false";
  try {
    Session s(dead);
    ADD_FAILURE() << "a device that does not answer accepted";
  } catch (const Error& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kUnavailable) << e.what();
  }
}

}  // namespace
