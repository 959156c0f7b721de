// ChunkRing: the USB reader's lock-free SPSC ring, with a real producer thread.
#include "magtrack/chunk_ring.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <cstdint>
#include <numeric>
#include <thread>
#include <vector>

namespace magtrack {
namespace {

TEST(ChunkRing, KeepsBytesTimesAndOrderAcrossSlotsAndPartialPops) {
  ChunkRing ring(8, 4);
  const std::vector<std::uint8_t> a{1, 2, 3, 4, 5, 6};  // split over two slots
  const std::vector<std::uint8_t> b{7, 8};
  ASSERT_TRUE(ring.push(a, 100));
  ASSERT_TRUE(ring.push(b, 200));
  std::uint8_t out[3] = {};
  std::uint64_t t = 0;
  ASSERT_EQ(ring.pop(out, t), 3u);
  EXPECT_EQ(out[0], 1);
  EXPECT_EQ(out[2], 3);
  EXPECT_EQ(t, 100u);
  ASSERT_EQ(ring.pop(out, t), 3u);  // 4 (slot 0), 5 6 (slot 1)
  EXPECT_EQ(out[0], 4);
  EXPECT_EQ(out[2], 6);
  ASSERT_EQ(ring.pop(out, t), 2u);
  EXPECT_EQ(out[1], 8);
  EXPECT_EQ(t, 200u);
  EXPECT_TRUE(ring.empty());
  EXPECT_EQ(ring.pop(out, t), 0u);
}

TEST(ChunkRing, FullRingDropsAndCountsNewBytes) {
  ChunkRing ring(3, 4);  // 2 usable slots
  const std::vector<std::uint8_t> ten(10, 9);
  EXPECT_FALSE(ring.push(ten, 1));  // 8 stored, 2 dropped
  EXPECT_EQ(ring.bytes_dropped(), 2u);
  EXPECT_FALSE(ring.push(ten, 2));
  EXPECT_EQ(ring.bytes_dropped(), 12u);
  std::uint8_t out[16];
  std::uint64_t t = 0;
  EXPECT_EQ(ring.pop(out, t), 8u);
  EXPECT_EQ(t, 1u);
}

TEST(ChunkRing, WaitTimesOutEmptyAndWakesOnNotify) {
  ChunkRing ring(4, 16);
  EXPECT_FALSE(ring.wait_readable(std::chrono::milliseconds(5)));
  std::thread waker([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    ring.notify();
  });
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_FALSE(ring.wait_readable(std::chrono::seconds(30)));  // woken, still empty
  waker.join();
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(30));
}

// A busy-polling consumer (USB transport read with a zero timeout): wait_readable(0) answers at once,
// and spinning on it receives every chunk a producer thread pushes, in order.
TEST(ChunkRing, ZeroTimeoutWaitAnswersAtOnceAndASpinningConsumerGetsEverything) {
  ChunkRing ring(64, 16);
  for (int i = 0; i < 1000; ++i) ASSERT_FALSE(ring.wait_readable(std::chrono::microseconds(0)));
  constexpr int kChunks = 2000;
  std::thread producer([&] {
    for (int i = 0; i < kChunks; ++i) {
      const std::uint8_t b[2] = {static_cast<std::uint8_t>(i), static_cast<std::uint8_t>(i >> 8)};
      while (!ring.push(b, static_cast<std::uint64_t>(i))) std::this_thread::yield();  // full: wait, do not drop
      if (i % 100 == 0) std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
  });
  int next = 0;
  std::uint64_t spins = 0;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (next < kChunks && std::chrono::steady_clock::now() < deadline) {
    if (!ring.wait_readable(std::chrono::microseconds(0))) {
      ++spins;
      continue;
    }
    std::uint8_t out[2];
    std::uint64_t t = 0;
    ASSERT_EQ(ring.pop(out, t), 2u);
    ASSERT_EQ(out[0] | (out[1] << 8), next);
    ASSERT_EQ(t, static_cast<std::uint64_t>(next));
    ++next;
  }
  producer.join();
  EXPECT_EQ(next, kChunks);
  EXPECT_GT(spins, 0u);
}

// A producer thread pushes 64-byte chunks (one slot each, so each is stored or dropped whole), chunk i
// stamped with time i and filled with a pattern of i, as fast as it can; the consumer pops one slot at a
// time, sometimes slowly. Every chunk either arrives intact and in order or is counted as dropped.
TEST(ChunkRing, ProducerThreadToConsumerLosesNothingUncounted) {
  constexpr std::size_t kSlot = 64;
  constexpr std::uint64_t kChunks = 200'000;
  ChunkRing ring(32, kSlot);
  auto pattern = [](std::uint64_t chunk, std::size_t j) { return static_cast<std::uint8_t>((chunk * 7 + j) % 251); };
  std::atomic<bool> done{false};
  std::thread producer([&] {
    std::uint8_t chunk[kSlot];
    for (std::uint64_t i = 0; i < kChunks; ++i) {
      for (std::size_t j = 0; j < kSlot; ++j) chunk[j] = pattern(i, j);
      (void)ring.push(chunk, i);
    }
    done = true;
    ring.notify();
  });
  std::uint8_t buf[kSlot];
  std::uint64_t received = 0, corrupt = 0, out_of_order = 0;
  std::uint64_t next_min = 0;
  for (;;) {
    std::uint64_t t = 0;
    const std::size_t n = ring.pop(buf, t);
    if (n == 0) {
      if (done.load() && ring.empty()) break;
      ring.wait_readable(std::chrono::milliseconds(50));
      continue;
    }
    ++received;
    if (n != kSlot) ++corrupt;
    for (std::size_t j = 0; j < n; ++j) corrupt += buf[j] != pattern(t, j) ? 1u : 0u;
    if (t < next_min) ++out_of_order;
    next_min = t + 1;
    if (received % 1000 == 0) std::this_thread::sleep_for(std::chrono::microseconds(200));  // fall behind
  }
  producer.join();
  EXPECT_EQ(corrupt, 0u);
  EXPECT_EQ(out_of_order, 0u);
  EXPECT_EQ(received * kSlot + ring.bytes_dropped(), kChunks * kSlot);
  EXPECT_GT(received, 0u);
}

TEST(ChunkRing, RejectsUselessSizes) {
  EXPECT_THROW(ChunkRing(1, 64), Error);
  EXPECT_THROW(ChunkRing(4, 0), Error);
}

}  // namespace
}  // namespace magtrack
