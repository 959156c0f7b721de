// Tracker: warm tracking within the Cramer-Rao bound, cold start after a jump, magnet absent, bad
// frames, the cold start by both of its paths and its seeds, options, and no heap allocation per frame
// (counted by a global operator new in this binary).
#include <Eigen/QR>
#include <gtest/gtest.h>
#include <magtrack/cold_start.hpp>
#include <magtrack/error.hpp>
#include <magtrack/tracker.hpp>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>
#include <random>
#include <vector>

#include "allocation_counter.hpp"
#include "fit_fixtures.hpp"


namespace magtrack {
namespace {

using testing::noisy_frame;
using testing::paper_static_truth;

constexpr double kSigma = 0.15e-6;

// A slow circle (radius 8 mm, 0.02 rad per frame = 0.16 mm) around the paper's static pose, the moment
// turning with it.
DipoleState circle_truth(int i) {
  DipoleState s = paper_static_truth();
  const double a = 0.02 * i;
  s.dipoles[0].position = Eigen::Vector3d(8e-3 * std::cos(a), 8e-3 * std::sin(a), 27e-3 + 3e-3 * std::sin(0.5 * a));
  s.dipoles[0].moment = 1.6e-3 * Eigen::Vector3d(std::cos(a), std::sin(a), 0.3).normalized();
  return s;
}

TEST(Tracker, FollowsAMovingMagnetWithinTheCramerRaoBound) {
  Tracker tracker(SensorArray::paper_3_plus_5(), TrackerOptions{});
  std::mt19937_64 rng(7);
  FieldFrame frame(8);
  for (int i = 0; i < 300; ++i) {
    const DipoleState truth = circle_truth(i);
    noisy_frame(tracker.fit(), truth, kSigma, rng, &frame);
    frame.sequence = static_cast<std::uint64_t>(i);
    frame.time = 0.01 * i;
    const Pose& pose = tracker.update(frame);
    ASSERT_EQ(pose.status, i == 0 ? TrackStatus::kReacquired : TrackStatus::kTracking)
        << "frame " << i << ": " << pose.fit.summary();
    EXPECT_EQ(pose.sequence, frame.sequence);
    EXPECT_EQ(pose.cold_start, i == 0);
    DipoleFitResult bound;
    ASSERT_TRUE(tracker.fit().cramer_rao_bound(truth, &bound));
    const Eigen::Vector3d err = pose.fit.dipoles[0].position - truth.dipoles[0].position;
    for (int a = 0; a < 3; ++a)
      EXPECT_LT(std::abs(err[a]), 5.0 * bound.dipoles[0].sigma_position[a]) << "frame " << i << " axis " << a;
  }
  const TrackerCounters& c = tracker.counters();
  EXPECT_EQ(c.frames, 300u);
  EXPECT_EQ(c.cold_starts, 1u);
  EXPECT_EQ(c.reacquired, 1u);
  EXPECT_EQ(c.tracked, 299u);
  EXPECT_EQ(c.warm_fits, 299u);
  EXPECT_EQ(c.losses, 0u);
  EXPECT_EQ(c.absent, 0u);
}

TEST(Tracker, AJumpToAFarPoseTriggersAColdStartAndReacquires) {
  Tracker tracker(SensorArray::paper_3_plus_5(), TrackerOptions{});
  std::mt19937_64 rng(11);
  FieldFrame frame(8);
  const DipoleState here = paper_static_truth();
  for (int i = 0; i < 5; ++i) {
    noisy_frame(tracker.fit(), here, kSigma, rng, &frame);
    tracker.update(frame);
  }
  ASSERT_EQ(tracker.pose().status, TrackStatus::kTracking);
  DipoleState there = here;
  // A pose the warm fit from `here` does not reach (it converges elsewhere or fails the tests).
  there.dipoles[0].position = Eigen::Vector3d(20e-3, -20e-3, 20e-3);
  there.dipoles[0].moment = Eigen::Vector3d(0.0, 0.0, -1.6e-3);
  noisy_frame(tracker.fit(), there, kSigma, rng, &frame);
  const Pose& pose = tracker.update(frame);
  ASSERT_EQ(pose.status, TrackStatus::kReacquired) << pose.fit.summary();
  EXPECT_TRUE(pose.cold_start);
  EXPECT_GT(pose.fits, 1);
  DipoleFitResult bound;
  ASSERT_TRUE(tracker.fit().cramer_rao_bound(there, &bound));
  const double tol = std::max(1e-3, 5.0 * bound.dipoles[0].sigma_position.norm());
  EXPECT_LT((pose.fit.dipoles[0].position - there.dipoles[0].position).norm(), tol);
  EXPECT_EQ(tracker.counters().cold_starts, 2u);
  // and then it tracks from there
  noisy_frame(tracker.fit(), there, kSigma, rng, &frame);
  EXPECT_EQ(tracker.update(frame).status, TrackStatus::kTracking);
}

TEST(Tracker, BackgroundOnlyFrameIsMagnetAbsent) {
  Tracker tracker(SensorArray::paper_3_plus_5(), TrackerOptions{});
  std::mt19937_64 rng(3);
  FieldFrame frame(8);
  const DipoleState truth = paper_static_truth();
  noisy_frame(tracker.fit(), truth, kSigma, rng, &frame);
  ASSERT_EQ(tracker.update(frame).status, TrackStatus::kReacquired);
  DipoleState removed = truth;
  removed.dipoles[0].moment.setZero();
  std::normal_distribution<double> n(0.0, kSigma);
  for (Eigen::Index k = 0; k < 8; ++k)
    for (int a = 0; a < 3; ++a) frame.field(a, k) = truth.background[a] + n(rng);
  const Pose& pose = tracker.update(frame);
  EXPECT_EQ(pose.status, TrackStatus::kMagnetAbsent);
  EXPECT_EQ(pose.fit.num_dipoles, 0);
  EXPECT_LT((pose.fit.background - truth.background).norm(), 5 * kSigma);
  EXPECT_LT(pose.background_only_chi2_per_dof, tracker.chi2_per_dof_threshold(21));
  EXPECT_FALSE(tracker.tracking());
  EXPECT_EQ(tracker.counters().absent, 1u);
  // the magnet comes back: cold start
  noisy_frame(tracker.fit(), truth, kSigma, rng, &frame);
  EXPECT_EQ(tracker.update(frame).status, TrackStatus::kReacquired);
}

TEST(Tracker, BadFramesAreInvalidAndDoNotLoseTheTrack) {
  Tracker tracker(SensorArray::paper_3_plus_5(), TrackerOptions{});
  std::mt19937_64 rng(5);
  FieldFrame frame(8);
  const DipoleState truth = paper_static_truth();
  noisy_frame(tracker.fit(), truth, kSigma, rng, &frame);
  ASSERT_EQ(tracker.update(frame).status, TrackStatus::kReacquired);

  FieldFrame nan = frame;
  nan.field(2, 4) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(tracker.update(nan).status, TrackStatus::kInvalidFrame);
  FieldFrame inf = frame;
  inf.field(0, 0) = std::numeric_limits<double>::infinity();
  EXPECT_EQ(tracker.update(inf).status, TrackStatus::kInvalidFrame);
  FieldFrame wrong(5);
  EXPECT_EQ(tracker.update(wrong).status, TrackStatus::kInvalidFrame);
  FieldFrame empty;
  EXPECT_EQ(tracker.update(empty).status, TrackStatus::kInvalidFrame);
  FieldFrame few = frame;
  for (std::size_t k = 0; k < 6; ++k) few.valid[k] = 0;
  EXPECT_EQ(tracker.update(few).status, TrackStatus::kInvalidFrame);
  FieldFrame mismatched = frame;
  mismatched.valid.push_back(1);  // valid has 9 entries, field 8 columns
  EXPECT_EQ(tracker.update(mismatched).status, TrackStatus::kInvalidFrame);
  EXPECT_EQ(tracker.counters().invalid, 6u);
  EXPECT_TRUE(tracker.tracking());

  // A NaN on a sensor flagged invalid is ignored; the track continues.
  nan.valid[4] = 0;
  const Pose& pose = tracker.update(nan);
  EXPECT_EQ(pose.status, TrackStatus::kTracking) << pose.fit.summary();
  EXPECT_EQ(pose.fit.num_residuals, 21);
}

// The cold start over the working volume by both of its paths: every sensor valid (the precomputed
// projection: coarse lattice, descent over the grids, seeds from the projection) and one sensor invalid
// (a linear solve per lattice point). Success as in the slow cold-start test: acceptable and within
// max(1 mm, 5 sigma) of the truth, sigma from the Cramer-Rao bound for the sensors used.
TEST(ColdStart, FindsTheMagnetWithEverySensorAndWithOneInvalid) {
  const TrackerOptions options;
  ColdStart cold(SensorArray::paper_3_plus_5(), options);
  std::mt19937_64 rng(29);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  FieldFrame frame(8);
  DipoleFitResult result, bound;
  for (int i = 0; i < 40; ++i) {
    DipoleState truth;
    truth.num_dipoles = 1;
    const Eigen::Vector3d fraction(u(rng), u(rng), u(rng));
    truth.dipoles[0].position = options.volume_min + (options.volume_max - options.volume_min).cwiseProduct(fraction);
    truth.dipoles[0].moment = 1.6e-3 * testing::random_unit(rng);
    truth.background = 48e-6 * testing::random_unit(rng);
    noisy_frame(cold.fit(), truth, kSigma, rng, &frame);
    for (const bool one_invalid : {false, true}) {
      frame.valid.assign(8, 1);
      if (one_invalid) frame.valid[static_cast<std::size_t>(i % 8)] = 0;
      ASSERT_TRUE(cold.fit().cramer_rao_bound(truth, &bound, frame.valid));
      const double tol = std::max(1e-3, 5.0 * bound.dipoles[0].sigma_position.norm());
      EXPECT_TRUE(cold.search(frame, &result)) << "pose " << i << ", one invalid " << one_invalid;
      EXPECT_LT((result.dipoles[0].position - truth.dipoles[0].position).norm(), tol)
          << "pose " << i << ", one invalid " << one_invalid << ": " << result.summary();
    }
  }
}

// The grid's seeds carry the linear stage's moment direction and background at their position, by both
// paths (precomputed projection, and a linear solve when a sensor is invalid): checked against the
// weighted least-squares solution for m and B0 at that position formed here from the model's columns.
TEST(ColdStart, GridSeedsCarryTheLinearStagesMomentAndBackground) {
  ColdStart cold(SensorArray::paper_3_plus_5(), TrackerOptions{});
  std::mt19937_64 rng(31);
  FieldFrame frame(8);
  DipoleState truth = paper_static_truth();
  truth.dipoles[0].position = Eigen::Vector3d(6e-3, -4e-3, 31e-3);
  noisy_frame(cold.fit(), truth, kSigma, rng, &frame);
  for (const bool one_invalid : {false, true}) {
    frame.valid.assign(8, 1);
    if (one_invalid) frame.valid[2] = 0;
    DipoleState seeds[3];
    ASSERT_EQ(cold.grid_minima(frame, 3, seeds), 3);
    for (const DipoleState& seed : seeds) {
      // Columns of the field (T) in m (A m^2) at the seed's position, then B0; rows of the valid sensors.
      Eigen::MatrixXd a = Eigen::MatrixXd::Zero(3 * 8, 6);
      FieldFrame column(8);
      for (int j = 0; j < 3; ++j) {
        DipoleState unit;
        unit.num_dipoles = 1;
        unit.dipoles[0].position = seed.dipoles[0].position;
        unit.dipoles[0].moment = Eigen::Vector3d::Unit(j);
        unit.background.setZero();
        cold.fit().predict(unit, &column);
        for (int k = 0; k < 8; ++k) a.block<3, 1>(3 * k, j) = column.field.col(k);
      }
      for (int k = 0; k < 8; ++k) a.block<3, 3>(3 * k, 3).setIdentity();
      Eigen::VectorXd b(3 * 8);
      for (int k = 0; k < 8; ++k) b.segment<3>(3 * k) = frame.field.col(k);
      for (int k = 0; k < 8; ++k)
        if (frame.valid[static_cast<std::size_t>(k)] == 0) {
          a.middleRows<3>(3 * k).setZero();
          b.segment<3>(3 * k).setZero();
        }
      const Eigen::VectorXd x = a.colPivHouseholderQr().solve(b);
      const Eigen::Vector3d m = x.head<3>(), b0 = x.tail<3>();
      // Seeds have |m| = expected_moment; the direction and B0 are the linear stage's.
      EXPECT_NEAR(seed.dipoles[0].moment.norm(), 1.6e-3, 1e-12);
      EXPECT_LT((seed.dipoles[0].moment.normalized() - m.normalized()).norm(), 1e-9) << "one invalid " << one_invalid;
      EXPECT_LT((seed.background - b0).norm(), 1e-9 * b0.norm() + 1e-15) << "one invalid " << one_invalid;
    }
  }
}

TEST(Tracker, ConstantVelocityPredictionFollowsAFastMagnet) {
  TrackerOptions o;
  o.predict_velocity = true;
  Tracker tracker(SensorArray::paper_3_plus_5(), o);
  std::mt19937_64 rng(9);
  FieldFrame frame(8);
  DipoleState truth = paper_static_truth(30e-3);
  int predicted = 0;
  for (int i = 0; i < 40; ++i) {
    truth.dipoles[0].position.x() = -20e-3 + 1e-3 * i;  // 1 mm per frame
    noisy_frame(tracker.fit(), truth, kSigma, rng, &frame);
    frame.sequence = static_cast<std::uint64_t>(i);
    frame.time = 0.001 * i;
    const Pose& pose = tracker.update(frame);
    ASSERT_TRUE(pose.ok()) << "frame " << i << ": " << pose.fit.summary();
    if (i > 0) {
      EXPECT_EQ(pose.status, TrackStatus::kTracking) << "frame " << i;
    }
    predicted += pose.predicted ? 1 : 0;
  }
  EXPECT_EQ(predicted, 38);  // from the third frame on
}

TEST(Tracker, ChiSquareThresholdIsTheTailQuantile) {
  Tracker tracker(SensorArray::paper_3_plus_5(), TrackerOptions{});
  // exact 1e-4 upper quantiles: dof 15: 44.263, dof 21: 54.438 (Wilson-Hilferty within 1 %)
  EXPECT_NEAR(tracker.chi2_per_dof_threshold(15) * 15, 44.263, 0.45);
  EXPECT_NEAR(tracker.chi2_per_dof_threshold(21) * 21, 54.438, 0.55);
  TrackerOptions fixed;
  fixed.max_chi2_per_dof = 4.0;
  Tracker t2(SensorArray::paper_3_plus_5(), fixed);
  EXPECT_EQ(t2.chi2_per_dof_threshold(15), 4.0);
  // The cold start tests its fits by the same thresholds.
  const ColdStart cold(SensorArray::paper_3_plus_5(), TrackerOptions{});
  EXPECT_EQ(cold.chi2_per_dof_threshold(15), tracker.chi2_per_dof_threshold(15));
  EXPECT_GT(cold.grid_points(), 500u);
}

TEST(Tracker, OptionsValidationNamesTheProblem) {
  std::string why;
  EXPECT_TRUE(TrackerOptions{}.IsValid(&why)) << why;
  TrackerOptions two;
  two.fit.num_dipoles = 2;
  EXPECT_FALSE(two.IsValid(&why));
  EXPECT_NE(why.find("num_dipoles"), std::string::npos);
  TrackerOptions box;
  box.volume_min.z() = 70e-3;
  EXPECT_FALSE(box.IsValid(&why));
  EXPECT_NE(why.find("volume"), std::string::npos);
  TrackerOptions pitch;
  pitch.grid_spacing = 0.0;
  EXPECT_FALSE(pitch.IsValid(&why));
  EXPECT_NE(why.find("grid_spacing"), std::string::npos);
  TrackerOptions cand;
  cand.cold_start_candidates = 0;
  EXPECT_FALSE(cand.IsValid(&why));
  TrackerOptions weights;
  weights.fit.sensor_weight = {1.0, 1.0};
  EXPECT_FALSE(weights.IsValid(8, &why));
  EXPECT_THROW(Tracker(SensorArray::paper_3_plus_5(), two), Error);
  EXPECT_THROW(Tracker(SensorArray::paper_3_plus_5(), weights), Error);
}

TEST(Tracker, NoHeapAllocationPerFrame) {
  Tracker tracker(SensorArray::paper_3_plus_5(), TrackerOptions{});
  std::mt19937_64 rng(13);
  constexpr int kWarmup = 20, kFrames = 1000;
  std::vector<FieldFrame> frames(kWarmup + kFrames, FieldFrame(8));
  std::vector<DipoleState> truths;
  for (int i = 0; i < kWarmup + kFrames; ++i) {
    truths.push_back(circle_truth(i));
    noisy_frame(tracker.fit(), truths.back(), kSigma, rng, &frames[static_cast<std::size_t>(i)]);
  }
  for (int i = 0; i < kWarmup; ++i) {
    ASSERT_TRUE(tracker.update(frames[static_cast<std::size_t>(i)]).ok());
  }

  long tracked = 0;
  long allocations = 0;
  {
    CountAllocations counter;
    for (int i = kWarmup; i < kWarmup + kFrames; ++i)
      tracked += tracker.update(frames[static_cast<std::size_t>(i)]).status == TrackStatus::kTracking ? 1 : 0;
    allocations = counter.count();
  }
  EXPECT_EQ(allocations, 0);
  EXPECT_EQ(tracked, kFrames);

  // DipoleFit::fit alone on the same frames.
  DipoleFitResult r;
  DipoleState guess = truths[kWarmup - 1];
  long converged = 0;
  {
    CountAllocations counter;
    for (int i = kWarmup; i < kWarmup + kFrames; ++i) {
      if (tracker.fit().fit(frames[static_cast<std::size_t>(i)], guess, &r)) {
        ++converged;
        guess = r.state();
      }
    }
    allocations = counter.count();
  }
  EXPECT_EQ(allocations, 0);
  EXPECT_EQ(converged, kFrames);

  // A cold start (after a jump) and magnet-absent and invalid frames do not allocate either.
  DipoleState far = truths[0];
  far.dipoles[0].position = Eigen::Vector3d(20e-3, -20e-3, 20e-3);
  far.dipoles[0].moment = Eigen::Vector3d(0.0, 0.0, -1.6e-3);
  FieldFrame jump(8), absent(8), invalid(8);
  noisy_frame(tracker.fit(), far, kSigma, rng, &jump);
  DipoleState none = far;
  none.dipoles[0].moment.setZero();
  noisy_frame(tracker.fit(), none, kSigma, rng, &absent);
  invalid.field.setConstant(std::numeric_limits<double>::quiet_NaN());
  TrackStatus s1{}, s2{}, s3{}, s4{};
  {
    CountAllocations counter;
    s1 = tracker.update(jump).status;
    s2 = tracker.update(absent).status;
    s3 = tracker.update(invalid).status;
    s4 = tracker.update(jump).status;
    allocations = counter.count();
  }
  EXPECT_EQ(allocations, 0);
  EXPECT_EQ(s1, TrackStatus::kReacquired);
  EXPECT_EQ(s2, TrackStatus::kMagnetAbsent);
  EXPECT_EQ(s3, TrackStatus::kInvalidFrame);
  EXPECT_EQ(s4, TrackStatus::kReacquired);
}

TEST(Tracker, AllocationCounterWorks) {
  static std::vector<int>* volatile sink = nullptr;
  CountAllocations counter;
  sink = new std::vector<int>(100);
  const long n = counter.count();
  delete sink;
  EXPECT_GE(n, 2);
}

}  // namespace
}  // namespace magtrack
