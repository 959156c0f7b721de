// PosePublisher and PoseSubscription: the lines are the JSON Lines rows (same keys, same numbers), the
// extras are appended, publishing allocates nothing, a reader that falls behind skips and counts, and
// a reader on another thread gets an increasing, whole sequence of lines. Several magnets: the line
// carries them as an array, each with the numbers of its m<i>_ columns in the rows.
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cstdio>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <magtrack/pose_output.hpp>
#include <magtrack/pose_publisher.hpp>
#include <magtrack/session.hpp>

#include "allocation_counter.hpp"

namespace magtrack {
namespace {

SessionOptions simulated(std::uint64_t frames, MotionModel motion = MotionModel::kNone) {
  SessionOptions o;
  o.simulation = SimulationOptions{};
  o.simulation->frames = frames;
  o.motion.model = motion;
  return o;
}

// A simulated run of the two-magnets scene tracked with `magnets` magnets.
SessionOptions simulated_magnets(std::uint64_t frames, int magnets, const char* scene = "two-magnets") {
  SessionOptions o = simulated(frames);
  o.simulation->scene = scene;
  o.magnets = magnets;
  return o;
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines;
  for (std::size_t start = 0, nl; (nl = text.find('\n', start)) != std::string::npos; start = nl + 1)
    lines.push_back(text.substr(start, nl - start));
  return lines;
}

// The JSON Lines rows `track --format jsonl --truth --no-timing` writes for session options `o`
// (motion_lag 0: with `--filter`).
std::vector<std::string> jsonl_rows_of(const SessionOptions& o, int motion_lag = -1) {
  Session s(o);
  char* data = nullptr;
  std::size_t size = 0;
  std::FILE* mem = open_memstream(&data, &size);
  {
    PoseRowWriter rows(mem, OutputFormat::kJsonl, /*no_timing=*/true, /*truth=*/true, o.magnets, motion_lag);
    s.run([&](const SessionFrame& f) { rows.write(f); });
    rows.flush();
  }
  std::fclose(mem);
  std::string text(data, size);
  std::free(data);
  return lines_of(text);
}

// The JSON Lines rows `track --format jsonl --truth` (with `motion`: `--filter`) writes for the same session.
std::vector<std::string> jsonl_rows(std::uint64_t frames, MotionModel motion = MotionModel::kNone) {
  return jsonl_rows_of(simulated(frames, motion), motion == MotionModel::kNone ? -1 : 0);
}

PosePublisherOptions options(std::size_t slots = 256) {
  PosePublisherOptions o;
  o.slots = slots;
  o.no_timing = true;
  o.truth = true;
  return o;
}

TEST(PosePublisher, LinesAreTheJsonLinesRows) {
  const std::vector<std::string> expected = jsonl_rows(120);
  Session s(simulated(120));
  PosePublisher pub(s.array().size(), options());
  PoseSubscription sub(pub);
  PoseSubscription with_extras(pub, /*extras=*/true);
  std::string line;
  std::size_t i = 0;
  s.run([&](const SessionFrame& f) {
    pub.publish(f, s);
    ASSERT_EQ(sub.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kPose);
    EXPECT_EQ(line, expected.at(i));
    ASSERT_EQ(with_extras.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kPose);
    const nlohmann::json j = nlohmann::json::parse(line);
    const nlohmann::json row = nlohmann::json::parse(expected.at(i));
    for (const auto& [key, value] : row.items()) EXPECT_EQ(j.at(key), value) << key;
    ASSERT_EQ(j.size(), row.size() + 2);
    ASSERT_EQ(j.at("b_uT").size(), s.array().size());
    for (std::size_t k = 0; k < s.array().size(); ++k)
      EXPECT_NEAR(j["b_uT"][k].get<double>(), f.field->field.col(static_cast<Eigen::Index>(k)).norm() * 1e6, 1e-3);
    EXPECT_EQ(j.at("recalibrate"), false);
    ++i;
  });
  EXPECT_EQ(i, expected.size());
  EXPECT_EQ(sub.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kTimeout);
  pub.close();
  EXPECT_EQ(sub.next(line, std::chrono::milliseconds(1000)), PoseSubscription::Next::kClosed);
  EXPECT_EQ(sub.delivered(), expected.size());
  EXPECT_EQ(sub.skipped(), 0u);
  EXPECT_EQ(pub.counters().poses, expected.size());
}

// With the motion filter: the same keys and numbers as track --filter's rows (fit_x_mm .. vx_mm_s ..).
TEST(PosePublisher, MotionFilterLinesAreTheJsonLinesRows) {
  const std::vector<std::string> expected = jsonl_rows(120, MotionModel::kConstantVelocity);
  Session s(simulated(120, MotionModel::kConstantVelocity));
  PosePublisherOptions o = options();
  o.motion = true;
  PosePublisher pub(s.array().size(), o);
  PoseSubscription sub(pub);
  std::string line;
  std::size_t i = 0;
  s.run([&](const SessionFrame& f) {
    pub.publish(f, s);
    ASSERT_EQ(sub.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kPose);
    EXPECT_EQ(line, expected.at(i));
    ++i;
  });
  ASSERT_EQ(i, expected.size());
  const nlohmann::json last = nlohmann::json::parse(expected.back());
  for (const char* key : {"fit_x_mm", "vx_mm_s", "filter_err_mm"}) EXPECT_TRUE(last.contains(key)) << key;
  EXPECT_TRUE(last.at("vx_mm_s").is_number()) << expected.back();
}

// Runs s through pub; the allocations of 200 publications of its 50th frame, after the warm-up (the
// formatter's buffers have grown).
long allocations_of_publishing(Session& s, PosePublisher& pub) {
  long allocations = -1;
  std::uint64_t n = 0;
  s.run([&](const SessionFrame& f) {
    if (++n == 50) {
      CountAllocations counter;
      for (int i = 0; i < 200; ++i) pub.publish(f, s);
      allocations = counter.count();
    } else {
      pub.publish(f, s);
    }
  });
  return allocations;
}

TEST(PosePublisher, PublishingAllocatesNothing) {
  Session s(simulated(300));
  PosePublisher pub(s.array().size(), options());
  EXPECT_EQ(allocations_of_publishing(s, pub), 0);
}

TEST(PosePublisher, SlowReaderSkipsToTheNewestAndCounts) {
  Session s(simulated(1000));
  PosePublisher pub(s.array().size(), options(/*slots=*/16));
  PoseSubscription sub(pub);  // opened before the first pose: starts at pose 0
  std::vector<std::uint64_t> seqs;
  s.run([&](const SessionFrame& f) { pub.publish(f, s); seqs.push_back(f.raw->sequence); });
  ASSERT_EQ(seqs.size(), 1000u);
  std::string line;
  ASSERT_EQ(sub.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kPose);
  EXPECT_EQ(nlohmann::json::parse(line).at("seq"), seqs.back());  // the newest, not the oldest kept
  EXPECT_EQ(sub.skipped(), 999u);
  EXPECT_EQ(sub.delivered(), 1u);
  // A pose the ring has moved past is refused, not torn.
  EXPECT_EQ(pub.read(0, line, false), PosePublisher::Read::kOverwritten);
  EXPECT_EQ(pub.read(1000, line, false), PosePublisher::Read::kNotYet);
}

TEST(PosePublisher, ConcurrentReaderGetsWholeIncreasingLines) {
  Session s(simulated(4000));
  PosePublisher pub(s.array().size(), options(/*slots=*/32));
  std::uint64_t delivered = 0, skipped = 0, bad = 0;
  std::int64_t last_seq = -1;
  bool started = false;
  std::atomic<bool> reader_ready{false};
  std::thread reader([&] {
    PoseSubscription sub(pub, true);
    reader_ready = true;
    std::string line;
    for (;;) {
      const PoseSubscription::Next n = sub.next(line, std::chrono::seconds(10));
      if (n != PoseSubscription::Next::kPose) break;
      const nlohmann::json j = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
      if (j.is_discarded() || !j.contains("recalibrate")) {
        ++bad;
        continue;
      }
      const std::int64_t seq = j.at("seq").get<std::int64_t>();
      if (seq <= last_seq) ++bad;
      last_seq = seq;
      started = true;
    }
    delivered = sub.delivered();
    skipped = sub.skipped();
  });
  while (!reader_ready) std::this_thread::yield();
  s.run([&](const SessionFrame& f) { pub.publish(f, s); });
  pub.close();
  reader.join();
  EXPECT_TRUE(started);
  EXPECT_EQ(bad, 0u);
  EXPECT_EQ(delivered + skipped, 4000u);  // the reader began before the first pose
}

// Several magnets: per frame the row's frame keys, and "magnets": one object per identity with that
// identity's m<i>_ columns under the one-magnet keys (the same numbers), labelled m1, m2, ...
void expect_line_is_the_row(const nlohmann::json& line, const nlohmann::json& row, int magnets) {
  ASSERT_TRUE(line.at("magnets").is_array());
  ASSERT_EQ(line.at("magnets").size(), static_cast<std::size_t>(magnets));
  std::size_t matched = 0;
  for (int i = 0; i < magnets; ++i) {
    const nlohmann::json& m = line["magnets"][static_cast<std::size_t>(i)];
    const std::string prefix = "m" + std::to_string(i + 1) + "_";
    EXPECT_EQ(m.at("id"), "m" + std::to_string(i + 1));
    for (const auto& [key, value] : m.items()) {
      if (key == "id") continue;
      EXPECT_EQ(value, row.at(prefix + key)) << prefix << key;
      ++matched;
    }
  }
  for (const auto& [key, value] : line.items()) {
    if (key == "magnets") continue;
    EXPECT_EQ(value, row.at(key == "num_magnets" ? "magnets" : key)) << key;
    ++matched;
  }
  EXPECT_EQ(matched, row.size());  // every column of the row is in the line, once
}

TEST(PosePublisher, SeveralMagnetsLinesCarryTheRowsNumbersAsAnArray) {
  for (const auto& [scene, magnets] : {std::pair{"two-magnets", 2}, std::pair{"three-magnets", 3}}) {
    SCOPED_TRACE(scene);
    const SessionOptions o = simulated_magnets(60, magnets, scene);
    const std::vector<std::string> expected = jsonl_rows_of(o);
    Session s(o);
    PosePublisherOptions po = options();
    po.magnets = magnets;
    PosePublisher pub(s.array().size(), po);
    ASSERT_EQ(pub.magnets(), magnets);
    PoseSubscription sub(pub), with_extras(pub, /*extras=*/true);
    std::string line;
    std::size_t i = 0, tracking = 0;
    s.run([&](const SessionFrame& f) {
      pub.publish(f, s);
      ASSERT_EQ(sub.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kPose);
      const nlohmann::json j = nlohmann::json::parse(line);
      const nlohmann::json row = nlohmann::json::parse(expected.at(i));
      expect_line_is_the_row(j, row, magnets);
      ASSERT_EQ(with_extras.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kPose);
      const nlohmann::json e = nlohmann::json::parse(line);
      EXPECT_EQ(e.at("magnets"), j.at("magnets"));
      EXPECT_EQ(e.at("b_uT").size(), s.array().size());
      EXPECT_EQ(e.at("recalibrate"), false);
      if (j.at("status") == "converged" && j.at("num_magnets") == magnets) ++tracking;
      ++i;
    });
    EXPECT_EQ(i, expected.size());
    EXPECT_GT(tracking, expected.size() / 2);  // the lines compared are of tracked magnets, mostly
  }
}

TEST(PosePublisher, PublishingSeveralMagnetsAllocatesNothing) {
  Session s(simulated_magnets(200, 2));
  PosePublisherOptions po = options();
  po.magnets = 2;
  PosePublisher pub(s.array().size(), po);
  PoseSubscription sub(pub, /*extras=*/true);
  std::string line;
  EXPECT_EQ(allocations_of_publishing(s, pub), 0);
  ASSERT_EQ(sub.next(line, std::chrono::milliseconds(0)), PoseSubscription::Next::kPose);  // skips to the newest
  EXPECT_EQ(nlohmann::json::parse(line).at("magnets").size(), 2u);
  EXPECT_GT(sub.skipped(), 0u);
  EXPECT_EQ(pub.counters().oversize, 0u);
}

}  // namespace
}  // namespace magtrack
