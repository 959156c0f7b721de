// magtrack-fw-sim --fault: the faulty link's plan parsing and what it does to a stream of frames.
#include "sim/host/link_faults.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>

namespace {

using magtrack::fw::sim::add_fault;
using magtrack::fw::sim::FaultPlan;
using magtrack::fw::sim::LinkFaults;

constexpr std::size_t kFrameBytes = 17;  // any length: the link only knows the 0xFF terminator
constexpr std::uint64_t kPeriodMs = 10;  // 100 frames per second

// A reply (no 0xFF in text) and then `frames` frames, frame i sent at board time i * kPeriodMs; returns
// what reaches the host, fed in chunks of `chunk` bytes.
std::vector<std::uint8_t> send(LinkFaults& link, std::size_t frames, std::size_t chunk = 7) {
  std::vector<std::uint8_t> board;
  std::vector<std::uint64_t> at;
  for (char c : std::string("ok start\r\n")) {
    board.push_back(static_cast<std::uint8_t>(c));
    at.push_back(0);
  }
  for (std::size_t f = 0; f < frames; ++f)
    for (std::size_t i = 0; i < kFrameBytes; ++i) {
      board.push_back(i + 1 == kFrameBytes ? 0xFF : static_cast<std::uint8_t>(0x40 + (f + i) % 0x80));
      at.push_back(f * kPeriodMs);
    }
  // As the board's pump does: a chunk holds bytes of one board millisecond, at most `chunk` of them.
  std::vector<std::uint8_t> out;
  for (std::size_t i = 0, end; i < board.size(); i = end) {
    for (end = i + 1; end < board.size() && end - i < chunk && at[end] == at[i]; ++end) {
    }
    link.apply(board.data() + i, end - i, at[i], out);
  }
  return out;
}

FaultPlan plan_of(const std::vector<std::string>& specs, std::uint64_t seed = 1) {
  FaultPlan p;
  p.seed = seed;
  for (const std::string& s : specs) {
    std::string why;
    EXPECT_TRUE(add_fault(s, p, why)) << s << ": " << why;
  }
  return p;
}

std::size_t terminators(const std::vector<std::uint8_t>& bytes) {
  return static_cast<std::size_t>(std::count(bytes.begin(), bytes.end(), 0xFF));
}

TEST(LinkFaults, ParsesEveryFaultAndRefusesMalformedOnesSayingWhy) {
  const FaultPlan p = plan_of({"drop:0.01", "garbage:1e-3", "stall:2:1.5", "stall:5:0.25", "disconnect:9.5"});
  EXPECT_DOUBLE_EQ(p.drop_rate, 0.01);
  EXPECT_DOUBLE_EQ(p.garbage_rate, 1e-3);
  ASSERT_EQ(p.stalls.size(), 2u);
  EXPECT_EQ(p.stalls[0].at_ms, 2000u);
  EXPECT_EQ(p.stalls[0].for_ms, 1500u);
  EXPECT_EQ(p.stalls[1].for_ms, 250u);
  EXPECT_EQ(p.disconnect_ms, 9500u);
  for (const char* bad : {"drop", "drop:", "drop:1.5", "drop:-0.1", "drop:nan", "drop:0.1x", "garbage:inf",
                          "stall:1", "stall:1:0", "stall:-1:2", "stall:1:2:3", "disconnect:", "disconnect:-3",
                          "unplug:3", ""}) {
    FaultPlan q;
    std::string why;
    EXPECT_FALSE(add_fault(bad, q, why)) << bad;
    EXPECT_NE(why.find(std::string("'") + bad + "'"), std::string::npos) << why;
  }
  FaultPlan twice = plan_of({"disconnect:1"});
  std::string why;
  EXPECT_FALSE(add_fault("disconnect:2", twice, why));
}

TEST(LinkFaults, WithoutFaultsEveryByteGoesThroughAndEveryFrameIsCounted) {
  LinkFaults link(FaultPlan{});
  const std::vector<std::uint8_t> out = send(link, 50);
  EXPECT_EQ(out.size(), 10 + 50 * kFrameBytes);
  EXPECT_EQ(link.counters().frames_sent, 50u);
  EXPECT_EQ(link.counters().frames_damaged, 0u);
}

// The host's handshake must get through: nothing is touched (or counted) before the board's `ok start`,
// not even the frames of an earlier stream still arriving when a new host connects.
TEST(LinkFaults, NothingBeforeTheStartReplyIsTouched) {
  LinkFaults link(plan_of({"drop:1", "garbage:1"}));
  const std::string before = "ok stop\r\n\x40\x42\xFF\x40\x44\xFFok id\r\nok st";  // a partial match, too
  std::vector<std::uint8_t> out;
  link.apply(reinterpret_cast<const std::uint8_t*>(before.data()), before.size(), 0, out);
  EXPECT_EQ(std::string(out.begin(), out.end()), before);
  EXPECT_EQ(link.counters().frames_sent, 0u);
  out = send(link, 3, 1);
  ASSERT_GE(out.size(), 10u);
  EXPECT_EQ(std::string(out.begin(), out.begin() + 10), "ok start\r\n");
  EXPECT_EQ(link.counters().frames_sent, 3u);
  EXPECT_EQ(link.counters().frames_damaged, 3u);
  EXPECT_EQ(link.counters().damaged_at_end, 3u);
}

TEST(LinkFaults, DropAndGarbageAreSeededAndAccountedFor) {
  LinkFaults a(plan_of({"drop:0.02", "garbage:0.01"}, 7)), b(plan_of({"drop:0.02", "garbage:0.01"}, 7));
  LinkFaults c(plan_of({"drop:0.02", "garbage:0.01"}, 8));
  const std::vector<std::uint8_t> out_a = send(a, 2000, 5), out_b = send(b, 2000, 64), out_c = send(c, 2000, 5);
  EXPECT_EQ(out_a, out_b) << "the same seed gives the same faults whatever the chunking";
  EXPECT_NE(out_a, out_c);
  const auto& k = a.counters();
  EXPECT_EQ(out_a.size(), 10 + 2000 * kFrameBytes - k.bytes_dropped + k.garbage_bytes);
  // About 2 % and 1 % of the 2000 x 17 bytes of the stream: loose bounds, the draws are fixed by the seed.
  EXPECT_GT(k.bytes_dropped, 400u);
  EXPECT_LT(k.bytes_dropped, 1000u);
  EXPECT_GT(k.garbage_bytes, 200u);
  EXPECT_LT(k.garbage_bytes, 500u);
  EXPECT_EQ(k.frames_sent, 2000u);
  EXPECT_GT(k.frames_damaged, 0u);
  EXPECT_LE(k.frames_damaged, k.bytes_dropped + k.garbage_bytes);
  EXPECT_EQ(k.frames_stalled, 0u);
}

// A stall swallows whole frames: those that start in [AT_S, AT_S + FOR_S) of the stream.
TEST(LinkFaults, AStallLosesWholeFramesAtFrameBoundaries) {
  LinkFaults link(plan_of({"stall:1:0.5"}));
  const std::vector<std::uint8_t> out = send(link, 300);
  // Frame f is sent f * 10 ms after `ok start`: frames 100..149 are in [1 s, 1.5 s).
  EXPECT_EQ(link.counters().frames_stalled, 50u);
  EXPECT_EQ(link.counters().frames_damaged, 50u);
  EXPECT_EQ(link.counters().damaged_at_end, 0u);
  EXPECT_EQ(out.size(), 10 + 250 * kFrameBytes);
  EXPECT_EQ(terminators(out), 250u);
}

TEST(LinkFaults, ADisconnectEndsTheLinkAfterAWholeFrame) {
  LinkFaults link(plan_of({"disconnect:2"}));
  const std::vector<std::uint8_t> out = send(link, 500, 3);
  EXPECT_TRUE(link.disconnected());
  EXPECT_EQ(link.counters().frames_sent, 200u);  // frames 0..199 are before 2 s
  EXPECT_EQ(out.size(), 10 + 200 * kFrameBytes);
  EXPECT_EQ(out.back(), 0xFF);
  EXPECT_NE(link.report().find("200 frames sent"), std::string::npos) << link.report();
  EXPECT_NE(link.report().find("disconnected 2.000 s into the stream"), std::string::npos) << link.report();
  // A new host (the next TCP connection) starts the plan again at the board's next `ok start`.
  link.restart();
  EXPECT_FALSE(link.disconnected());
  (void)send(link, 500, 3);
  EXPECT_EQ(link.counters().frames_sent, 400u);
}

}  // namespace
