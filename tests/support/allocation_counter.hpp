// Counting allocator for tests that prove a path allocates nothing: every global operator new and delete
// form of the test executable goes through it (allocation_counter.cpp, linked once into each test
// executable that includes this header; it counts only while a CountAllocations is alive).
//   { CountAllocations counter; run(); EXPECT_EQ(counter.count(), 0); }
#pragma once

#include <atomic>

namespace magtrack_test {
inline std::atomic<long> g_allocations{0};
inline std::atomic<bool> g_counting{false};
// Defined in allocation_counter.cpp: a test executable that uses CountAllocations without the counting
// operators fails to link instead of counting nothing.
extern const bool allocation_counter_linked;
}  // namespace magtrack_test

namespace {
struct CountAllocations {
  CountAllocations() {
    magtrack_test::g_allocations = 0;
    magtrack_test::g_counting = true;
  }
  ~CountAllocations() { magtrack_test::g_counting = false; }
  // -1 (never a count) if the flag were false; reading it is what makes the link need the .cpp.
  long count() const { return magtrack_test::allocation_counter_linked ? magtrack_test::g_allocations.load() : -1; }
};
}  // namespace
