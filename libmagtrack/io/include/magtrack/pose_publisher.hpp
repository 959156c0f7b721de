// PosePublisher: hands a session's poses from the tracking thread to any number of readers on other
// threads (a live web view, a pose stream) without ever making the tracking thread wait for them.
//
//   magtrack::PosePublisher publisher(session.array().size());
//   session.run([&](const SessionFrame& f) { publisher.publish(f, session); });   // the tracking thread
//   publisher.close();
//
//   magtrack::PoseSubscription sub(publisher);                                     // a reader's thread
//   std::string line;
//   while (sub.next(line, std::chrono::seconds(1)) != PoseSubscription::Next::kClosed) send(line);
//
// Each pose is formatted once, on the tracking thread, as the JSON object of a JSON Lines pose row
// (PoseJsonFormatter: the same keys and numbers as `magtrack-cli track --format jsonl`; with several
// magnets MultiPoseJsonFormatter's object, the magnets as an array) into the next slot of a fixed ring.
// Per frame: no allocation (once the formatter's buffer has grown), no lock, no system call unless a
// reader sleeps waiting for the next pose (then one futex wake).
//
// Slots are sequence-locked: a reader copies a slot and checks that it was not rewritten meanwhile. A
// reader that falls more than half the ring behind (a slow network client) jumps to the newest pose;
// the poses it passed over are counted (PoseSubscription::skipped()), never waited for.
#pragma once

#include "magtrack/export.hpp"

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/pose_output.hpp"
#include "magtrack/session.hpp"

namespace magtrack {

struct MAGTRACK_EXPORT PosePublisherOptions {
  std::size_t slots = 256;         // ring length (a power of two is not required)
  std::size_t slot_bytes = 8192;   // longest pose line kept; a longer one is dropped (counted)
  bool no_timing = false;          // the pose keys: pose_columns(no_timing, truth)
  bool truth = false;
  bool motion = false;             // with the motion filter's columns (motion_columns(truth))
  int magnets = 1;                 // > 1: the session tracks several (SessionFrame::poses; no motion filter)
};

// The publisher's counters, as readers see them (each read atomically; together they are a snapshot of
// a moment within one frame).
struct MAGTRACK_EXPORT PublisherCounters {
  std::uint64_t poses = 0;             // published
  std::uint64_t oversize = 0;          // poses longer than slot_bytes, dropped
  std::uint64_t frames_missing = 0;    // the decoder's: frames lost in sequence gaps
  std::uint64_t frames_rejected = 0;   // the decoder's: corrupted runs rejected
  std::uint64_t excluded_readings = 0; // sensor readings the calibration marked invalid
  bool recalibrate = false;            // the temperature alert
  double rate_hz = 0.0;                // poses per second over the last second or so
  bool closed = false;
};

class MAGTRACK_EXPORT PosePublisher {
 public:
  // sensors: the array's size (the per-sensor field magnitudes of the extras).
  explicit PosePublisher(std::size_t sensors, const PosePublisherOptions& options = {});
  ~PosePublisher();
  PosePublisher(const PosePublisher&) = delete;
  PosePublisher& operator=(const PosePublisher&) = delete;

  // The tracking thread. frame.pose (one magnet) or frame.poses (several) must be set; `session` gives
  // the counters. Never blocks.
  void publish(const SessionFrame& frame, const Session& session) noexcept;
  // No more poses: readers get what is left, then kClosed. (Also from the tracking thread.)
  void close() noexcept;

  // Any thread.
  std::uint64_t published() const noexcept { return head_.load(std::memory_order_acquire); }
  PublisherCounters counters() const noexcept;
  // The keys of a one-magnet pose (with several magnets: multi_formatter()'s).
  const std::vector<Column>& columns() const noexcept { return formatter_.columns(); }
  int magnets() const noexcept { return multi_ ? multi_->magnets() : 1; }
  const MultiPoseJsonFormatter* multi_formatter() const noexcept { return multi_.get(); }
  std::size_t slots() const noexcept { return slots_; }

  enum class Read : std::uint8_t { kPose, kNotYet, kOverwritten };
  // Copies pose `index` (0 = the first published) into `out`: the JSON object of its row, or with
  // `extras` the same object with "b_uT" (per-sensor |B|, uT; null for an invalid reading) and
  // "recalibrate" (the temperature alert) appended. kOverwritten: the ring has moved past it.
  Read read(std::uint64_t index, std::string& out, bool extras) const;
  // Waits until pose `index` is published or the publisher is closed, at most `timeout`; true when
  // pose `index` is there.
  bool wait_for(std::uint64_t index, std::chrono::milliseconds timeout) const;

 private:
  struct Slot;
  void store(std::string_view pose, std::string_view extras) noexcept;
  void update_counters(const Session& session, bool recalibrate) noexcept;
  void wake() noexcept;

  PoseJsonFormatter formatter_;
  std::unique_ptr<MultiPoseJsonFormatter> multi_;  // several magnets
  std::size_t slots_, slot_words_;
  std::unique_ptr<std::atomic<std::uint64_t>[]> ring_;  // per slot: sequence, lengths, slot_words_ words
  std::string extras_;                                  // the tracking thread's scratch (reserved)
  std::string staging_;

  std::atomic<std::uint64_t> head_{0};
  mutable std::atomic<std::uint32_t> epoch_{0};    // bumped per pose and at close (the futex word)
  mutable std::atomic<std::uint32_t> waiters_{0};
  std::atomic<bool> closed_{false};
  std::atomic<std::uint64_t> oversize_{0}, missing_{0}, rejected_{0}, excluded_{0};
  std::atomic<bool> recalibrate_{false};
  std::atomic<double> rate_hz_{0.0};
  std::chrono::steady_clock::time_point rate_start_{};
  std::uint64_t rate_start_poses_ = 0;
};

// One reader's position in a publisher's poses. Starts at the newest pose published (or the first one
// to come). One thread per subscription.
class MAGTRACK_EXPORT PoseSubscription {
 public:
  explicit PoseSubscription(const PosePublisher& publisher, bool extras = false);
  enum class Next : std::uint8_t { kPose, kTimeout, kClosed };
  // The next pose into `out` (PosePublisher::read), waiting at most `timeout` for it. A reader more
  // than half the ring behind jumps to the newest pose and counts the ones passed over.
  Next next(std::string& out, std::chrono::milliseconds timeout);
  std::uint64_t delivered() const noexcept { return delivered_; }
  std::uint64_t skipped() const noexcept { return skipped_; }

 private:
  const PosePublisher& publisher_;
  bool extras_;
  std::uint64_t cursor_;
  std::uint64_t delivered_ = 0, skipped_ = 0;
};

}  // namespace magtrack
