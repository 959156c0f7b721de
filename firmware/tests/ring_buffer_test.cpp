// The SPSC ring buffer with its producer and consumer in different threads (on the target: the
// USART receive interrupt and the main loop): every byte arrives once, in order.
#include "util/ring_buffer.hpp"

#include <gtest/gtest.h>

#include <cstdint>
#include <thread>

namespace magtrack::fw {
namespace {

TEST(RingBufferConcurrency, ProducerAndConsumerInDifferentContextsLoseAndReorderNothing) {
  util::RingBuffer<256> rb;
  constexpr std::uint32_t kBytes = 200'000;
  std::thread producer([&rb] {
    std::uint32_t sent = 0;
    while (sent < kBytes) {
      std::uint8_t chunk[7];
      const std::uint32_t n = kBytes - sent < 7 ? kBytes - sent : 7;
      for (std::uint32_t i = 0; i < n; ++i) chunk[i] = static_cast<std::uint8_t>((sent + i) * 31u);
      const std::size_t pushed = rb.push(chunk, n);
      if (pushed == 0) std::this_thread::yield();
      sent += static_cast<std::uint32_t>(pushed);
    }
  });
  std::uint32_t received = 0, wrong = 0;
  while (received < kBytes) {
    std::uint8_t out[13];
    const std::size_t n = rb.pop(out, sizeof out);
    if (n == 0) std::this_thread::yield();
    for (std::size_t i = 0; i < n; ++i, ++received)
      if (out[i] != static_cast<std::uint8_t>(received * 31u)) ++wrong;
  }
  producer.join();
  EXPECT_EQ(wrong, 0u);
  EXPECT_TRUE(rb.empty());
}

TEST(RingBufferConcurrency, ClearDropsWhatIsQueued) {
  util::RingBuffer<16> rb;
  const std::uint8_t a[] = {1, 2, 3};
  rb.push(a, 3);
  rb.clear();
  EXPECT_TRUE(rb.empty());
  EXPECT_EQ(rb.push(a, 3), 3u);
  std::uint8_t out[4] = {};
  EXPECT_EQ(rb.pop(out, 4), 3u);
  EXPECT_EQ(out[2], 3);
}

}  // namespace
}  // namespace magtrack::fw
