// MotionFilter and the Tracker with it: the fast circle (10 mm at 2 turns/s, 100 Sa/s) loses fewer
// frames than the plain warm start and the filtered and smoothed poses have a smaller RMS error than
// the fits; where the plain warm start does fail (the circle at z = 20 mm with 3 of 4 frames dropped)
// the filter's prediction avoids the cold starts; a still magnet's filtered mean is unbiased (tested
// against the Cramer-Rao bound); gates, gaps, options; no heap allocation per frame.
//
// "Lost" in the tracker: a frame whose warm fit fails needs a cold start (status kReacquired when that
// finds the magnet, kLost when it does not either). The cold start finds the magnet on every frame of
// these scenes, so no frame is kLost with or without the filter; what the prediction saves is the cold
// starts (not_warm below) and iterations.
#include <gtest/gtest.h>
#include <Eigen/LU>
#include <magtrack/error.hpp>
#include <magtrack/motion_filter.hpp>
#include <magtrack/tracker.hpp>

#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <vector>

#include "allocation_counter.hpp"
#include "fit_fixtures.hpp"

namespace magtrack {
namespace {

using testing::noisy_frame;
using testing::paper_static_truth;

constexpr double kSigma = 0.15e-6;
constexpr double kRate = 100.0;

// Paper Fig. 5's circle (radius 10 mm about the array axis, moment radial) at `turns` per second.
DipoleState fast_circle(int i, double turns, double height) {
  DipoleState s = paper_static_truth();
  const double a = 2.0 * std::numbers::pi * turns * i / kRate;
  const Eigen::Vector3d radial(std::cos(a), std::sin(a), 0.0);
  s.dipoles[0].position = 10e-3 * radial + Eigen::Vector3d(0.0, 0.0, height);
  s.dipoles[0].moment = 1.625e-3 * radial;
  return s;
}

struct RunFigures {
  int frames = 0;
  int not_warm = 0;  // frames after the first without a warm-tracked pose (a cold start was needed)
  int lost = 0;      // kLost frames
  double iterations = 0.0;  // mean LM iterations of the accepted fits
  double fits_per_frame = 0.0;  // DipoleFit::fit calls per frame (warm, retried and cold-start fits)
  double fit_rms_mm = 0.0, filter_rms_mm = 0.0, smoothed_rms_mm = 0.0, bound_rms_mm = 0.0;
};

// Frames i with i % keep_every != 0 are dropped (never given to the tracker) when keep_every > 1.
RunFigures run_circle(const TrackerOptions& o, double turns, double height, int frames, std::uint64_t seed,
                      int keep_every = 1) {
  Tracker tracker(SensorArray::paper_3_plus_5(), o);
  std::mt19937_64 rng(seed);
  FieldFrame frame(8);
  std::vector<DipoleState> truths;
  RunFigures f;
  double fit2 = 0, filt2 = 0, smooth2 = 0, bound2 = 0;
  int nfit = 0, nfilt = 0, nsmooth = 0;
  auto add_smoothed = [&](const MotionEstimate& s) {
    if (!s.valid) return;
    smooth2 += (s.position - truths[s.sequence].dipoles[0].position).squaredNorm();
    ++nsmooth;
  };
  for (int i = 0; i < frames; ++i) {
    truths.push_back(fast_circle(i, turns, height));
    if (keep_every > 1 && i % keep_every != 0) continue;
    ++f.frames;
    noisy_frame(tracker.fit(), truths.back(), kSigma, rng, &frame);
    frame.sequence = static_cast<std::uint64_t>(i);
    frame.time = i / kRate;
    const Pose& pose = tracker.update(frame);
    if (i > 0 && pose.status != TrackStatus::kTracking) ++f.not_warm;
    if (pose.status == TrackStatus::kLost) ++f.lost;
    f.fits_per_frame += pose.fits;
    if (pose.ok()) {
      f.iterations += pose.fit.iterations;
      const Eigen::Vector3d& p = truths.back().dipoles[0].position;
      fit2 += (pose.fit.dipoles[0].position - p).squaredNorm();
      ++nfit;
      DipoleFitResult bound;
      if (tracker.fit().cramer_rao_bound(truths.back(), &bound)) bound2 += bound.dipoles[0].sigma_position.squaredNorm();
      if (pose.motion.valid) {
        filt2 += (pose.motion.position - p).squaredNorm();
        ++nfilt;
      }
    }
    add_smoothed(pose.smoothed);
  }
  MotionEstimate rest;
  while (tracker.motion_filter().finish(&rest)) add_smoothed(rest);
  f.iterations /= std::max(nfit, 1);
  f.fits_per_frame /= std::max(f.frames, 1);
  f.fit_rms_mm = 1e3 * std::sqrt(fit2 / std::max(nfit, 1));
  f.bound_rms_mm = 1e3 * std::sqrt(bound2 / std::max(nfit, 1));
  f.filter_rms_mm = nfilt > 0 ? 1e3 * std::sqrt(filt2 / nfilt) : std::nan("");
  f.smoothed_rms_mm = nsmooth > 0 ? 1e3 * std::sqrt(smooth2 / nsmooth) : std::nan("");
  return f;
}

void print(const char* name, const RunFigures& f) {
  std::printf("%-20s %d frames: %d not warm-tracked (%d lost), %.2f fits per frame, %.2f iterations; RMS error fit "
              "%.5f mm, filter %.5f mm, smoothed %.5f mm; bound %.5f mm\n",
              name, f.frames, f.not_warm, f.lost, f.fits_per_frame, f.iterations, f.fit_rms_mm, f.filter_rms_mm,
              f.smoothed_rms_mm, f.bound_rms_mm);
}

TrackerOptions with_filter(MotionModel model, int lag = 0) {
  TrackerOptions o;
  o.motion.model = model;
  o.motion.smoother_lag = lag;
  return o;
}

TEST(MotionFilter, FastCircleLosesFewerFramesAndCutsTheError) {
  constexpr int kFrames = 1000;  // 10 turns
  for (double height : {26e-3, 20e-3}) {
    std::printf("circle of 10 mm at 2 turns/s, 100 Sa/s, z = %.0f mm\n", height * 1e3);
    const RunFigures plain = run_circle(TrackerOptions{}, 2.0, height, kFrames, 21);
    TrackerOptions cvp;
    cvp.predict_velocity = true;
    const RunFigures velocity = run_circle(cvp, 2.0, height, kFrames, 21);
    const RunFigures cv = run_circle(with_filter(MotionModel::kConstantVelocity, 10), 2.0, height, kFrames, 21);
    const RunFigures ca = run_circle(with_filter(MotionModel::kConstantAcceleration, 10), 2.0, height, kFrames, 21);
    print("plain warm start", plain);
    print("predict_velocity", velocity);
    print("filter cv, lag 10", cv);
    print("filter ca, lag 10", ca);
    for (const RunFigures* f : {&cv, &ca}) {
      // The varpro warm start converges from the last pose even here (1.3 mm and 7 degrees per frame): the
      // plain warm start loses no frame, and the filter must not lose any either.
      EXPECT_LE(f->not_warm, plain.not_warm);
      EXPECT_LE(f->lost, plain.lost);
      // The prediction starts the fit nearer: fewer iterations.
      EXPECT_LT(f->iterations, plain.iterations);
      EXPECT_LT(f->smoothed_rms_mm, f->fit_rms_mm);
      EXPECT_LE(f->filter_rms_mm, 1.001 * f->fit_rms_mm);
    }
    // The constant-acceleration model fits the circle: a third fewer iterations, and the smoother cuts the
    // error by a fifth (z = 20 mm: the fits are 5x more precise, the motion model's share larger).
    EXPECT_LT(ca.iterations, 0.75 * plain.iterations);
    EXPECT_LT(ca.smoothed_rms_mm, 0.85 * ca.fit_rms_mm);
    if (height > 25e-3) {
      EXPECT_LT(ca.filter_rms_mm, 0.98 * ca.fit_rms_mm);
    }
  }
}

TEST(MotionFilter, PredictionAvoidsTheColdStartsOfFastMotionWithDroppedFrames) {
  // The circle at z = 20 mm with 3 of every 4 frames dropped (25 Sa/s): 4 turns/s moves the magnet
  // 10 mm and turns its moment by 58 degrees between the frames the tracker gets. From the last pose
  // the warm start falls outside the fit's basin on a good share of the frames (the plain warm start
  // needed a cold start on 93 of 250 frames when this test was written, at 3 turns/s on 20); the
  // filter's prediction is within a fraction of that step (the model error of constant velocity over
  // one interval, a |v|^2 dt^2 / r ~ 4 mm here, and much less after the velocity has settled), so it
  // needs them on a few frames at most, and fewer fits per frame (a cold start runs one fit or more
  // after the failed warm fit; the mean iterations of the accepted fits are no measure here: the plain
  // warm start's hard frames end in a cold-start fit from a near seed). No frame may be lost by either
  // (the cold start finds the magnet).
  constexpr int kFrames = 1000;
  for (double turns : {3.0, 4.0}) {
    std::printf("circle of 10 mm at %.0f turns/s, z = 20 mm, 100 Sa/s with 3 of 4 frames dropped\n", turns);
    const RunFigures plain = run_circle(TrackerOptions{}, turns, 20e-3, kFrames, 21, 4);
    const RunFigures cv = run_circle(with_filter(MotionModel::kConstantVelocity), turns, 20e-3, kFrames, 21, 4);
    const RunFigures ca = run_circle(with_filter(MotionModel::kConstantAcceleration), turns, 20e-3, kFrames, 21, 4);
    print("plain warm start", plain);
    print("filter cv", cv);
    print("filter ca", ca);
    // The scene does defeat the plain warm start (else this test would show nothing).
    EXPECT_GE(plain.not_warm, plain.frames / 20);
    EXPECT_EQ(plain.lost, 0);
    for (const RunFigures* f : {&cv, &ca}) {
      EXPECT_EQ(f->lost, 0);
      // Only the start, before the velocity is known, may need a cold start.
      EXPECT_LE(f->not_warm, 3);
      EXPECT_LT(f->fits_per_frame, plain.fits_per_frame);
      // The filtered estimate is not worse than the fits (within round-off) and the fits stay at the bound.
      EXPECT_LE(f->filter_rms_mm, 1.001 * f->fit_rms_mm);
      EXPECT_LT(f->fit_rms_mm, 1.2 * f->bound_rms_mm);
    }
  }
}

TEST(MotionFilter, StillMagnetIsUnbiased) {
  // The paper's static pose, 4000 frames: the filtered positions' mean error must be consistent with 0
  // at the bound: |mean| < 4 sigma_CRB / sqrt(N) per axis (the filter's DC gain is 1, so the mean of its
  // estimates has the variance of the mean of the fits, up to the start's transient); and its RMS error
  // is not above the fits'.
  constexpr int kFrames = 4000;
  for (MotionModel model : {MotionModel::kConstantVelocity, MotionModel::kConstantAcceleration}) {
    Tracker tracker(SensorArray::paper_3_plus_5(), with_filter(model));
    const DipoleState truth = paper_static_truth();
    DipoleFitResult bound;
    ASSERT_TRUE(tracker.fit().cramer_rao_bound(truth, &bound));
    const Eigen::Vector3d sigma = bound.dipoles[0].sigma_position;
    std::mt19937_64 rng(31);
    FieldFrame frame(8);
    Eigen::Vector3d sum_fit = Eigen::Vector3d::Zero(), sum_filter = Eigen::Vector3d::Zero();
    double fit2 = 0, filter2 = 0;
    for (int i = 0; i < kFrames; ++i) {
      noisy_frame(tracker.fit(), truth, kSigma, rng, &frame);
      frame.sequence = static_cast<std::uint64_t>(i);
      frame.time = i / kRate;
      const Pose& pose = tracker.update(frame);
      ASSERT_TRUE(pose.ok() && pose.motion.valid) << i;
      const Eigen::Vector3d ef = pose.fit.dipoles[0].position - truth.dipoles[0].position;
      const Eigen::Vector3d em = pose.motion.position - truth.dipoles[0].position;
      sum_fit += ef;
      sum_filter += em;
      fit2 += ef.squaredNorm();
      filter2 += em.squaredNorm();
    }
    const Eigen::Vector3d mean_filter = sum_filter / kFrames, mean_fit = sum_fit / kFrames;
    std::printf("still magnet, %s: mean error filter (%.2f, %.2f, %.2f) um, fits (%.2f, %.2f, %.2f) um, "
                "4 sigma/sqrt(N) (%.2f, %.2f, %.2f) um; RMS filter %.4f mm, fits %.4f mm; %llu restarts\n",
                to_string(model), mean_filter.x() * 1e6, mean_filter.y() * 1e6, mean_filter.z() * 1e6,
                mean_fit.x() * 1e6, mean_fit.y() * 1e6, mean_fit.z() * 1e6, 4e6 * sigma.x() / std::sqrt(kFrames),
                4e6 * sigma.y() / std::sqrt(kFrames), 4e6 * sigma.z() / std::sqrt(kFrames),
                1e3 * std::sqrt(filter2 / kFrames), 1e3 * std::sqrt(fit2 / kFrames),
                static_cast<unsigned long long>(tracker.motion_filter().counters().restarts));
    for (int a = 0; a < 3; ++a) EXPECT_LT(std::abs(mean_filter[a]), 4.0 * sigma[a] / std::sqrt(kFrames)) << a;
    EXPECT_LE(filter2, fit2);
    EXPECT_EQ(tracker.motion_filter().counters().restarts, 1u);
  }
}

TEST(MotionFilter, AJumpFailsTheGateAndRestartsAtTheFit) {
  MotionFilterOptions o;
  o.model = MotionModel::kConstantVelocity;
  MotionFilter filter(o);
  DipoleFitResult fit;
  fit.num_dipoles = 1;
  fit.covariance = Eigen::MatrixXd::Identity(9, 9) * 1e-10;  // 10 um per axis
  fit.dipoles[0].moment = Eigen::Vector3d(1.6e-3, 0, 0);
  for (int i = 0; i < 20; ++i) {
    fit.dipoles[0].position = Eigen::Vector3d(1e-3 * i, 0, 26e-3);  // 0.1 m/s
    const MotionEstimate& e = filter.update(fit, 0.01 * i, static_cast<std::uint64_t>(i));
    ASSERT_TRUE(e.valid);
    if (i > 5) {
      EXPECT_NEAR(e.velocity.x(), 0.1, 1e-3) << i;
      EXPECT_FALSE(e.restarted);
    }
  }
  Dipole p;
  ASSERT_TRUE(filter.predict(0.2, 20, &p));
  EXPECT_NEAR(p.position.x(), 20e-3, 1e-5);
  fit.dipoles[0].position = Eigen::Vector3d(-10e-3, 5e-3, 30e-3);  // a knock: 30 mm away
  const MotionEstimate& e = filter.update(fit, 0.2, 20);
  EXPECT_TRUE(e.restarted);
  EXPECT_EQ((e.position - fit.dipoles[0].position).norm(), 0.0);
  EXPECT_EQ(filter.counters().gated, 1u);
  // A gap longer than max_gap restarts too; a miss drops the state.
  fit.dipoles[0].position.x() += 1e-4;
  EXPECT_TRUE(filter.update(fit, 2.0, 200).restarted);
  filter.miss(2.01, 201);
  EXPECT_FALSE(filter.active());
  EXPECT_FALSE(filter.predict(2.02, 202, &p));
  EXPECT_EQ(filter.counters().restarts, 3u);
}

// The filter's block-structured update against the textbook one written out densely (Bar-Shalom et al.,
// Sections 6.3 and 6.5): x' = F x, P' = F P F^T + Q, K = P H^T (H P H^T + R)^-1, on the position
// filter of both models, with a full (correlated) measurement covariance and uneven frame intervals.
template <int N>
void expect_textbook_kalman(MotionModel model) {
  constexpr int S = 3 * N;
  using Mat = Eigen::Matrix<double, S, S>;
  using Vec = Eigen::Matrix<double, S, 1>;
  MotionFilterOptions o;
  o.model = model;
  o.gate_probability = 1e-12;  // a wide gate: no restart in this run
  MotionFilter filter(o);
  const double sigma = o.position_noise_or_default();
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n01;
  Eigen::Matrix3d a;
  a << 3, 1, 0.5, 0, 2, 0.7, 0, 0, 1.5;
  const Eigen::Matrix3d r = 1e-10 * a * a.transpose();  // about 20 um, correlated axes
  DipoleFitResult fit;
  fit.num_dipoles = 1;
  fit.covariance = Eigen::MatrixXd::Identity(9, 9) * 1e-12;
  fit.covariance.topLeftCorner<3, 3>() = r;
  fit.dipoles[0].moment = Eigen::Vector3d(1.6e-3, 0, 0);
  Vec x = Vec::Zero();
  Mat P = Mat::Zero();
  double t = 0.0;
  for (int i = 0; i < 40; ++i) {
    const double dt = 0.01 * (1.0 + 0.5 * (i % 3));
    t += dt;
    const Eigen::Vector3d truth(0.05 * t, -0.02 * t + 0.3 * t * t, 26e-3);
    fit.dipoles[0].position = truth + 1e-5 * Eigen::Vector3d(n01(rng), n01(rng), n01(rng));
    const MotionEstimate& e = filter.update(fit, t, static_cast<std::uint64_t>(i));
    ASSERT_TRUE(e.valid);
    const Eigen::Vector3d z = fit.dipoles[0].position;
    if (i == 0) {  // the start: at the fit, the derivatives' sigmas from the options
      x.template head<3>() = z;
      P.template topLeftCorner<3, 3>() = r;
      P.template block<3, 3>(3, 3) = Eigen::Matrix3d::Identity() * o.initial_speed * o.initial_speed;
      if constexpr (N == 3) P.template block<3, 3>(6, 6) = Eigen::Matrix3d::Identity() * o.initial_acceleration * o.initial_acceleration;
      ASSERT_TRUE(e.restarted);
    } else {
      Mat F = Mat::Identity();
      F.template block<3, 3>(0, 3).diagonal().setConstant(dt);
      Eigen::Matrix<double, N, 1> g;
      if constexpr (N == 2) {
        g << 0.5 * dt * dt, dt;
      } else {
        F.template block<3, 3>(3, 6).diagonal().setConstant(dt);
        F.template block<3, 3>(0, 6).diagonal().setConstant(0.5 * dt * dt);
        g << dt * dt * dt / 6.0, 0.5 * dt * dt, dt;
      }
      Mat Q = Mat::Zero();
      for (int k = 0; k < N; ++k)
        for (int l = 0; l < N; ++l) Q.template block<3, 3>(3 * k, 3 * l) = Eigen::Matrix3d::Identity() * sigma * sigma * g(k) * g(l);
      x = F * x;
      P = F * P * F.transpose() + Q;
      Eigen::Matrix<double, 3, S> H = Eigen::Matrix<double, 3, S>::Zero();
      H.template leftCols<3>().setIdentity();
      const Eigen::Matrix3d Sm = H * P * H.transpose() + r;
      const Eigen::Matrix<double, S, 3> K = P * H.transpose() * Sm.inverse();
      const Eigen::Vector3d y = z - H * x;
      EXPECT_NEAR(e.innovation_chi2, y.dot(Sm.inverse() * y), 1e-9 * (1.0 + e.innovation_chi2)) << i;
      x += K * y;
      P = (Mat::Identity() - K * H) * P;
      ASSERT_FALSE(e.restarted) << i;
    }
    const double p_scale = P.template topLeftCorner<3, 3>().norm();
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(e.position(k), x(k), 1e-12) << i;
      EXPECT_NEAR(e.velocity(k), x(3 + k), 1e-9) << i;
      if constexpr (N == 3) {
        EXPECT_NEAR(e.acceleration(k), x(6 + k), 1e-6 * (1.0 + std::abs(x(6 + k)))) << i;
      }
      for (int l = 0; l < 3; ++l) EXPECT_NEAR(e.position_covariance(k, l), P(k, l), 1e-9 * p_scale) << i;
    }
  }
}

TEST(MotionFilter, MatchesTheTextbookKalmanFilter) {
  expect_textbook_kalman<2>(MotionModel::kConstantVelocity);
  expect_textbook_kalman<3>(MotionModel::kConstantAcceleration);
}

TEST(MotionFilter, OptionsAreChecked) {
  std::string why;
  MotionFilterOptions o;
  o.smoother_lag = 5;
  EXPECT_FALSE(o.IsValid(&why));
  EXPECT_NE(why.find("smoother"), std::string::npos);
  o.model = MotionModel::kConstantAcceleration;
  EXPECT_TRUE(o.IsValid(&why)) << why;
  o.position_noise = -1;
  EXPECT_FALSE(o.IsValid(&why));
  o.position_noise = 0;
  o.smoother_lag = MotionFilterOptions::kMaxSmootherLag + 1;
  EXPECT_FALSE(o.IsValid(&why));
  EXPECT_THROW(MotionFilter{o}, Error);
  TrackerOptions t;
  t.motion = o;
  EXPECT_FALSE(t.IsValid(8, &why));
  MotionModel m{};
  EXPECT_TRUE(parse_motion_model("ca", &m));
  EXPECT_EQ(m, MotionModel::kConstantAcceleration);
  EXPECT_FALSE(parse_motion_model("kalman", &m));
}

TEST(MotionFilter, NoHeapAllocationPerFrame) {
  for (MotionModel model : {MotionModel::kConstantVelocity, MotionModel::kConstantAcceleration}) {
    Tracker tracker(SensorArray::paper_3_plus_5(), with_filter(model, 20));
    std::mt19937_64 rng(13);
    std::vector<FieldFrame> frames(600, FieldFrame(8));
    for (std::size_t i = 0; i < frames.size(); ++i) {
      noisy_frame(tracker.fit(), fast_circle(static_cast<int>(i), 2.0, 26e-3), kSigma, rng, &frames[i]);
      frames[i].sequence = i;
      frames[i].time = static_cast<double>(i) / kRate;
    }
    for (std::size_t i = 0; i < 50; ++i) ASSERT_TRUE(tracker.update(frames[i]).ok());
    FieldFrame invalid(8);
    invalid.field.setConstant(std::numeric_limits<double>::quiet_NaN());
    long allocations = 0, smoothed = 0;
    {
      CountAllocations counter;
      for (std::size_t i = 50; i < frames.size(); ++i) {
        if (i == 300) tracker.update(invalid);
        smoothed += tracker.update(frames[i]).smoothed.valid ? 1 : 0;
      }
      MotionEstimate rest;
      while (tracker.motion_filter().finish(&rest)) smoothed += rest.valid ? 1 : 0;
      allocations = counter.count();
    }
    EXPECT_EQ(allocations, 0);
    EXPECT_GT(smoothed, 500);
  }
}

}  // namespace
}  // namespace magtrack
