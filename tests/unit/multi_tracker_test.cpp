// MultiTracker: two magnets found with no prior and tracked, identities kept through a close pass, a
// magnet leaving and coming back under its identity, a missing magnet not fitted to the noise, bad
// frames, options, and no heap allocation per frame (counted by a global operator new in this binary).
#include <gtest/gtest.h>
#include <magtrack/error.hpp>
#include <magtrack/multi_tracker.hpp>
#include <magtrack/sim.hpp>

#include <cmath>
#include <random>
#include <vector>

#include "allocation_counter.hpp"
#include "fit_fixtures.hpp"

namespace magtrack {
namespace {

constexpr double kSigma = 0.15e-6;
const Eigen::Vector3d kBackground(20e-6, -5e-6, -43e-6);

// The several-magnet scenes' array: two 4 x 4 boards at 15 mm pitch, 16 mm apart (32 sensors).
SensorArray grid32() { return SensorArray::grid(4, 4, 15e-3, 0.0, 2); }

MultiTrackerOptions two_magnet_options() {
  MultiTrackerOptions o;
  o.max_magnets = 2;
  return o;
}

DipoleState two_still_magnets() {
  DipoleState s;
  s.num_dipoles = 2;
  s.dipoles[0] = {Eigen::Vector3d(-10e-3, 4e-3, 27e-3), Eigen::Vector3d(1.6e-3, 0.0, 0.0)};
  s.dipoles[1] = {Eigen::Vector3d(9e-3, -6e-3, 32e-3), Eigen::Vector3d(0.0, 0.6e-3, 1.5e-3)};
  s.background = kBackground;
  return s;
}

// The frame of the scene's truth at time t plus white noise.
void scene_frame(const DipoleFit& fit, const sim::Scene& scene, double t, std::mt19937_64& rng, FieldFrame* frame,
                 DipoleState* truth) {
  const sim::SceneState st = scene.at(t);
  truth->num_dipoles = static_cast<int>(st.dipoles.size());
  for (std::size_t j = 0; j < st.dipoles.size(); ++j) truth->dipoles[j] = st.dipoles[j];
  truth->background = st.background;
  testing::noisy_frame(fit, *truth, kSigma, rng, frame);
  frame->time = t;
}

TEST(MultiTracker, FindsTwoMagnetsWithNoPriorThenTracksThemWarm) {
  MultiTracker tracker(grid32(), two_magnet_options());
  std::mt19937_64 rng(5);
  FieldFrame frame(32);
  const DipoleState truth = two_still_magnets();
  DipoleFitResult bound;
  ASSERT_TRUE(tracker.fit(2).cramer_rao_bound(truth, &bound));
  std::array<int, 2> truth_of{-1, -1};
  for (int i = 0; i < 50; ++i) {
    testing::noisy_frame(tracker.fit(2), truth, kSigma, rng, &frame);
    frame.sequence = static_cast<std::uint64_t>(i);
    frame.time = 0.01 * i;
    const MultiPose& pose = tracker.update(frame);
    ASSERT_EQ(pose.status, i == 0 ? TrackStatus::kReacquired : TrackStatus::kTracking) << "frame " << i << ": " << pose.fit.summary();
    ASSERT_EQ(pose.num_magnets, 2);
    EXPECT_EQ(pose.cold_start, i == 0);
    for (int id = 0; id < 2; ++id) {
      const MagnetTrack& m = pose.magnets[static_cast<std::size_t>(id)];
      ASSERT_TRUE(m.ok());
      EXPECT_EQ(m.status, i == 0 ? TrackStatus::kReacquired : TrackStatus::kTracking);
      EXPECT_EQ(m.frames, static_cast<std::uint64_t>(i + 1));
      // Which truth magnet this identity is, fixed by the first frame and never changing.
      const int j = (m.estimate.position - truth.dipoles[0].position).norm() <
                            (m.estimate.position - truth.dipoles[1].position).norm()
                        ? 0
                        : 1;
      if (i == 0) truth_of[static_cast<std::size_t>(id)] = j;
      EXPECT_EQ(j, truth_of[static_cast<std::size_t>(id)]) << "identity swap at frame " << i;
      const Eigen::Vector3d err = m.estimate.position - truth.dipoles[static_cast<std::size_t>(j)].position;
      for (int a = 0; a < 3; ++a)
        EXPECT_LT(std::abs(err[a]), 5.0 * bound.dipoles[static_cast<std::size_t>(j)].sigma_position[a])
            << "frame " << i << " magnet " << id << " axis " << a;
    }
  }
  EXPECT_NE(truth_of[0], truth_of[1]);
  EXPECT_EQ(tracker.counters().cold_starts, 1u);
  EXPECT_EQ(tracker.counters().magnets_added, 2u);
}

// Crossing paths: the two-magnets scene (8 mm apart, one above the other, at each pass), one full period.
// Per identity the RMS position error stays within 1.2 times the RMS joint Cramer-Rao bound, and no
// identity ever changes truth magnet.
TEST(MultiTracker, CrossingPathsKeepTheirIdentitiesAtTheBound) {
  MultiTracker tracker(grid32(), two_magnet_options());
  const sim::Scene scene = sim::Scene::two_magnets();
  std::mt19937_64 rng(17);
  FieldFrame frame(32);
  DipoleState truth;
  DipoleFitResult bound;
  std::array<int, 2> truth_of{-1, -1};
  std::array<double, 2> err2{}, crb2{};
  int frames_ok = 0;
  double closest = 1.0;
  for (int i = 0; i < 1000; ++i) {
    scene_frame(tracker.fit(2), scene, 0.01 * i, rng, &frame, &truth);
    frame.sequence = static_cast<std::uint64_t>(i);
    closest = std::min(closest, (truth.dipoles[0].position - truth.dipoles[1].position).norm());
    const MultiPose& pose = tracker.update(frame);
    ASSERT_TRUE(pose.ok()) << "frame " << i << ": " << pose.fit.summary();
    ASSERT_EQ(pose.num_magnets, 2) << "frame " << i;
    ASSERT_TRUE(tracker.fit(2).cramer_rao_bound(truth, &bound));
    ++frames_ok;
    for (int id = 0; id < 2; ++id) {
      const MagnetTrack& m = pose.magnets[static_cast<std::size_t>(id)];
      const int j = (m.estimate.position - truth.dipoles[0].position).norm() <
                            (m.estimate.position - truth.dipoles[1].position).norm()
                        ? 0
                        : 1;
      if (truth_of[static_cast<std::size_t>(id)] < 0) truth_of[static_cast<std::size_t>(id)] = j;
      ASSERT_EQ(j, truth_of[static_cast<std::size_t>(id)]) << "identity swap at frame " << i;
      err2[static_cast<std::size_t>(id)] += (m.estimate.position - truth.dipoles[static_cast<std::size_t>(j)].position).squaredNorm();
      crb2[static_cast<std::size_t>(id)] += bound.dipoles[static_cast<std::size_t>(j)].sigma_position.squaredNorm();
    }
  }
  EXPECT_LT(closest, 8.5e-3);  // the scene does pass close
  for (int id = 0; id < 2; ++id) {
    const double rms = std::sqrt(err2[static_cast<std::size_t>(id)] / frames_ok);
    const double crb = std::sqrt(crb2[static_cast<std::size_t>(id)] / frames_ok);
    std::printf("magnet %d: RMS error %.4f mm, RMS bound %.4f mm, ratio %.3f\n", id + 1, rms * 1e3, crb * 1e3, rms / crb);
    EXPECT_LT(rms, 1.2 * crb) << "magnet " << id;
  }
  EXPECT_EQ(tracker.counters().cold_starts, 1u);
}

TEST(MultiTracker, AMagnetLeavesAndComesBackUnderItsIdentity) {
  MultiTracker tracker(grid32(), two_magnet_options());
  std::mt19937_64 rng(23);
  FieldFrame frame(32);
  DipoleState both = two_still_magnets();
  DipoleState one = both;
  one.num_dipoles = 1;  // magnet 1 only: the other is gone (taken far away)
  std::uint64_t seq = 0;
  auto step = [&](const DipoleState& truth) -> const MultiPose& {
    testing::noisy_frame(tracker.fit(truth.num_dipoles), truth, kSigma, rng, &frame);
    frame.sequence = seq;
    frame.time = 0.01 * static_cast<double>(seq);
    ++seq;
    return tracker.update(frame);
  };
  for (int i = 0; i < 5; ++i) ASSERT_EQ(step(both).num_magnets, 2);
  int second = -1;  // identity of truth magnet 1 (the one that leaves)
  for (int id = 0; id < 2; ++id)
    if ((tracker.pose().magnets[static_cast<std::size_t>(id)].estimate.position - both.dipoles[1].position).norm() < 2e-3) second = id;
  ASSERT_GE(second, 0);
  const int first = 1 - second;
  for (int i = 0; i < 20; ++i) {
    const MultiPose& pose = step(one);
    ASSERT_TRUE(pose.ok()) << "frame " << i << ": " << pose.fit.summary();
    EXPECT_EQ(pose.num_magnets, 1) << "frame " << i;
    EXPECT_EQ(pose.magnets[static_cast<std::size_t>(second)].status, TrackStatus::kMagnetAbsent) << "frame " << i;
    EXPECT_TRUE(pose.magnets[static_cast<std::size_t>(first)].ok()) << "frame " << i;
    EXPECT_LT((pose.magnets[static_cast<std::size_t>(first)].estimate.position - both.dipoles[0].position).norm(), 1e-3);
  }
  const MultiPose& back = step(both);
  ASSERT_TRUE(back.ok()) << back.fit.summary();
  ASSERT_EQ(back.num_magnets, 2);
  EXPECT_EQ(back.magnets[static_cast<std::size_t>(second)].status, TrackStatus::kReacquired);
  EXPECT_EQ(back.magnets[static_cast<std::size_t>(first)].status, TrackStatus::kTracking);
  EXPECT_LT((back.magnets[static_cast<std::size_t>(second)].estimate.position - both.dipoles[1].position).norm(), 1e-3);
  EXPECT_GE(tracker.counters().magnets_dropped, 1u);
}

// One magnet and a tracker allowed two: the second is never fitted to the noise.
TEST(MultiTracker, AMissingMagnetIsNotFittedToTheNoise) {
  MultiTracker tracker(grid32(), two_magnet_options());
  std::mt19937_64 rng(29);
  FieldFrame frame(32);
  DipoleState one = two_still_magnets();
  one.num_dipoles = 1;
  for (int i = 0; i < 200; ++i) {
    one.dipoles[0].position.x() = -10e-3 + 1e-4 * i;
    testing::noisy_frame(tracker.fit(1), one, kSigma, rng, &frame);
    frame.sequence = static_cast<std::uint64_t>(i);
    const MultiPose& pose = tracker.update(frame);
    ASSERT_TRUE(pose.ok()) << "frame " << i;
    ASSERT_EQ(pose.num_magnets, 1) << "frame " << i << ": " << pose.fit.summary();
  }
  EXPECT_EQ(tracker.counters().magnets_added, 1u);
}

TEST(MultiTracker, BackgroundOnlyAndBadFrames) {
  MultiTracker tracker(grid32(), two_magnet_options());
  std::mt19937_64 rng(31);
  FieldFrame frame(32);
  testing::noisy_frame(tracker.fit(2), two_still_magnets(), kSigma, rng, &frame);
  ASSERT_EQ(tracker.update(frame).num_magnets, 2);
  FieldFrame bad = frame;
  bad.field(1, 3) = std::nan("");
  const MultiPose& invalid = tracker.update(bad);
  EXPECT_EQ(invalid.status, TrackStatus::kInvalidFrame);
  EXPECT_EQ(invalid.magnets[0].status, TrackStatus::kInvalidFrame);
  // the tracks survive a bad frame
  testing::noisy_frame(tracker.fit(2), two_still_magnets(), kSigma, rng, &frame);
  EXPECT_EQ(tracker.update(frame).status, TrackStatus::kTracking);
  FieldFrame wrong(8);
  EXPECT_EQ(tracker.update(wrong).status, TrackStatus::kInvalidFrame);
  std::normal_distribution<double> n(0.0, kSigma);
  for (Eigen::Index k = 0; k < 32; ++k)
    for (int a = 0; a < 3; ++a) frame.field(a, k) = kBackground[a] + n(rng);
  const MultiPose& none = tracker.update(frame);
  EXPECT_EQ(none.status, TrackStatus::kMagnetAbsent);
  EXPECT_EQ(none.num_magnets, 0);
  EXPECT_EQ(none.magnets[0].status, TrackStatus::kMagnetAbsent);
  EXPECT_EQ(none.magnets[1].status, TrackStatus::kMagnetAbsent);
}

TEST(MultiTracker, OptionsValidationNamesTheProblem) {
  MultiTrackerOptions o;
  o.max_magnets = 5;
  EXPECT_THROW(MultiTracker(grid32(), o), Error);
  o.max_magnets = 4;  // 27 parameters for the 24 components of the paper's 8 sensors
  try {
    MultiTracker t(SensorArray::paper_3_plus_5(), o);
    FAIL() << "accepted 4 magnets on 8 sensors";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("4 magnets need 27 parameters"), std::string::npos) << e.what();
  }
  o.max_magnets = 2;
  o.tracker.fit.num_dipoles = 2;
  EXPECT_THROW(MultiTracker(grid32(), o), Error);
  o.tracker.fit.num_dipoles = 1;
  o.significance = -1;
  EXPECT_THROW(MultiTracker(grid32(), o), Error);
}

TEST(MultiTracker, NoHeapAllocationPerFrame) {
  MultiTracker tracker(grid32(), two_magnet_options());
  const sim::Scene scene = sim::Scene::two_magnets();
  std::mt19937_64 rng(37);
  std::vector<FieldFrame> frames(64, FieldFrame(32));
  DipoleState truth;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    scene_frame(tracker.fit(2), scene, 0.01 * static_cast<double>(i), rng, &frames[i], &truth);
    frames[i].sequence = i;
  }
  for (int i = 0; i < 4; ++i) tracker.update(frames[static_cast<std::size_t>(i)]);  // warm-up
  {
    CountAllocations counter;
    for (std::size_t i = 4; i < frames.size(); ++i) tracker.update(frames[i]);
    EXPECT_EQ(counter.count(), 0) << "warm frames";
  }
  ASSERT_EQ(tracker.pose().num_magnets, 2);
  EXPECT_EQ(tracker.counters().cold_starts, 1u);
  tracker.reset();
  {
    CountAllocations counter;
    tracker.update(frames[10]);  // the cold start
    EXPECT_EQ(counter.count(), 0) << "cold start";
  }
  EXPECT_EQ(tracker.pose().num_magnets, 2);
}

}  // namespace
}  // namespace magtrack
