#include "magtrack/pose_publisher.hpp"

#include <fmt/format.h>

#include <climits>
#include <cmath>
#include <cstring>
#include <ctime>
#include <iterator>

#include <linux/futex.h>
#include <sys/syscall.h>
#include <unistd.h>

namespace magtrack {
namespace {

static_assert(sizeof(std::atomic<std::uint32_t>) == sizeof(std::uint32_t) &&
                  std::atomic<std::uint32_t>::is_always_lock_free,
              "the futex word must be a plain 32-bit integer");
static_assert(std::atomic<std::uint64_t>::is_always_lock_free, "the ring's words must be lock-free");

constexpr std::size_t kHeaderWords = 2;  // per slot: sequence (2 index + 1 while written, 2 index + 2 after), lengths

std::uint32_t* futex_word(std::atomic<std::uint32_t>& a) { return reinterpret_cast<std::uint32_t*>(&a); }

void futex_wait(std::atomic<std::uint32_t>& word, std::uint32_t expected, std::chrono::nanoseconds timeout) {
  const auto ns = timeout.count() > 0 ? timeout.count() : 0;
  timespec ts{static_cast<std::time_t>(ns / 1'000'000'000), static_cast<long>(ns % 1'000'000'000)};
  ::syscall(SYS_futex, futex_word(word), FUTEX_WAIT_PRIVATE, expected, &ts, nullptr, 0);
}

void futex_wake_all(std::atomic<std::uint32_t>& word) {
  ::syscall(SYS_futex, futex_word(word), FUTEX_WAKE_PRIVATE, INT_MAX, nullptr, nullptr, 0);
}

}  // namespace

PosePublisher::PosePublisher(std::size_t sensors, const PosePublisherOptions& options)
    : formatter_(options.no_timing, options.truth, options.motion),
      multi_(options.magnets > 1
                 ? std::make_unique<MultiPoseJsonFormatter>(options.magnets, options.no_timing, options.truth)
                 : nullptr),
      slots_(options.slots < 2 ? 2 : options.slots),
      slot_words_((options.slot_bytes + 7) / 8),
      ring_(std::make_unique<std::atomic<std::uint64_t>[]>(slots_ * (kHeaderWords + slot_words_))) {
  // "b_uT":[...] at most 12 characters a sensor, plus the alert.
  extras_.reserve(64 + 16 * sensors);
  staging_.resize(slot_words_ * 8);
  for (std::size_t i = 0; i < slots_ * (kHeaderWords + slot_words_); ++i) ring_[i].store(0, std::memory_order_relaxed);
}

PosePublisher::~PosePublisher() = default;

void PosePublisher::publish(const SessionFrame& f, const Session& session) noexcept {
  if (f.pose == nullptr && (f.poses == nullptr || !multi_)) return;  // not a frame this publisher can format
  const std::string_view pose = multi_ && f.poses != nullptr ? multi_->format(f) : formatter_.format(f);
  extras_.clear();
  auto out = std::back_inserter(extras_);
  extras_ += "\"b_uT\":";
  if (f.field == nullptr) {
    extras_ += "null";
  } else {
    extras_ += '[';
    for (std::size_t k = 0; k < f.field->size(); ++k) {
      if (k != 0) extras_ += ',';
      const double b_ut = f.field->field.col(static_cast<Eigen::Index>(k)).norm() * 1e6;
      if (f.field->valid[k] != 0 && std::isfinite(b_ut)) fmt::format_to(out, "{:.3f}", b_ut);
      else extras_ += "null";
    }
    extras_ += ']';
  }
  extras_ += f.recalibrate ? ",\"recalibrate\":true}" : ",\"recalibrate\":false}";
  update_counters(session, f.recalibrate);
  store(pose, extras_);
}

void PosePublisher::update_counters(const Session& session, bool recalibrate) noexcept {
  const DecoderCounters& d = session.decoder_counters();
  missing_.store(d.frames_missing, std::memory_order_relaxed);
  rejected_.store(d.frames_rejected(), std::memory_order_relaxed);
  excluded_.store(session.counters().excluded_readings, std::memory_order_relaxed);
  recalibrate_.store(recalibrate, std::memory_order_relaxed);
  const auto now = std::chrono::steady_clock::now();
  const std::uint64_t poses = head_.load(std::memory_order_relaxed);
  if (rate_start_poses_ == 0 && rate_start_ == std::chrono::steady_clock::time_point{}) {
    rate_start_ = now;
    rate_start_poses_ = poses;
    return;
  }
  const double dt = std::chrono::duration<double>(now - rate_start_).count();
  if (dt >= 1.0) {
    rate_hz_.store(static_cast<double>(poses - rate_start_poses_) / dt, std::memory_order_relaxed);
    rate_start_ = now;
    rate_start_poses_ = poses;
  }
}

void PosePublisher::store(std::string_view pose, std::string_view extras) noexcept {
  const std::size_t total = pose.size() + extras.size();
  if (pose.empty() || total > slot_words_ * 8) {
    oversize_.fetch_add(1, std::memory_order_relaxed);
    return;
  }
  std::memcpy(staging_.data(), pose.data(), pose.size());
  std::memcpy(staging_.data() + pose.size(), extras.data(), extras.size());
  const std::uint64_t index = head_.load(std::memory_order_relaxed);
  std::atomic<std::uint64_t>* slot = &ring_[(index % slots_) * (kHeaderWords + slot_words_)];
  slot[0].store(2 * index + 1, std::memory_order_relaxed);
  std::atomic_thread_fence(std::memory_order_release);  // readers that see a word below see the odd sequence
  slot[1].store(pose.size() | (static_cast<std::uint64_t>(extras.size()) << 32), std::memory_order_relaxed);
  const std::size_t words = (total + 7) / 8;
  for (std::size_t w = 0; w < words; ++w) {
    std::uint64_t v = 0;
    std::memcpy(&v, staging_.data() + 8 * w, 8);
    slot[kHeaderWords + w].store(v, std::memory_order_relaxed);
  }
  slot[0].store(2 * index + 2, std::memory_order_release);
  head_.store(index + 1, std::memory_order_release);
  wake();
}

void PosePublisher::wake() noexcept {
  epoch_.fetch_add(1, std::memory_order_seq_cst);
  if (waiters_.load(std::memory_order_seq_cst) != 0) futex_wake_all(epoch_);
}

void PosePublisher::close() noexcept {
  closed_.store(true, std::memory_order_seq_cst);
  wake();
}

PublisherCounters PosePublisher::counters() const noexcept {
  PublisherCounters c;
  c.poses = head_.load(std::memory_order_acquire);
  c.oversize = oversize_.load(std::memory_order_relaxed);
  c.frames_missing = missing_.load(std::memory_order_relaxed);
  c.frames_rejected = rejected_.load(std::memory_order_relaxed);
  c.excluded_readings = excluded_.load(std::memory_order_relaxed);
  c.recalibrate = recalibrate_.load(std::memory_order_relaxed);
  c.rate_hz = rate_hz_.load(std::memory_order_relaxed);
  c.closed = closed_.load(std::memory_order_acquire);
  return c;
}

PosePublisher::Read PosePublisher::read(std::uint64_t index, std::string& out, bool extras) const {
  if (index >= head_.load(std::memory_order_acquire)) return Read::kNotYet;
  const std::atomic<std::uint64_t>* slot = &ring_[(index % slots_) * (kHeaderWords + slot_words_)];
  const std::uint64_t before = slot[0].load(std::memory_order_acquire);
  if (before != 2 * index + 2) return Read::kOverwritten;
  const std::uint64_t lengths = slot[1].load(std::memory_order_relaxed);
  const std::size_t pose_len = lengths & 0xffffffffu;
  const std::size_t extras_len = lengths >> 32;
  const std::size_t total = pose_len + extras_len;
  if (pose_len == 0 || total > slot_words_ * 8) return Read::kOverwritten;  // torn lengths: rewritten meanwhile
  const std::size_t words = (total + 7) / 8;
  out.resize(words * 8);
  for (std::size_t w = 0; w < words; ++w) {
    const std::uint64_t v = slot[kHeaderWords + w].load(std::memory_order_relaxed);
    std::memcpy(out.data() + 8 * w, &v, 8);
  }
  std::atomic_thread_fence(std::memory_order_acquire);  // the copy happens before the second look
  if (slot[0].load(std::memory_order_relaxed) != before) return Read::kOverwritten;
  if (extras) {
    out.resize(total);
    out[pose_len - 1] = ',';  // the pose's closing brace; the extras bring their own
  } else {
    out.resize(pose_len);
  }
  return Read::kPose;
}

bool PosePublisher::wait_for(std::uint64_t index, std::chrono::milliseconds timeout) const {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    if (head_.load(std::memory_order_acquire) > index) return true;
    if (closed_.load(std::memory_order_acquire)) return head_.load(std::memory_order_acquire) > index;
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) return false;
    // Announce the wait, then look again: a publish after the look changes the epoch, so the futex wait
    // returns at once; a publish before it is seen by the look.
    const std::uint32_t epoch = epoch_.load(std::memory_order_seq_cst);
    waiters_.fetch_add(1, std::memory_order_seq_cst);
    if (head_.load(std::memory_order_seq_cst) <= index && !closed_.load(std::memory_order_seq_cst))
      futex_wait(epoch_, epoch, deadline - now);
    waiters_.fetch_sub(1, std::memory_order_seq_cst);
  }
}

PoseSubscription::PoseSubscription(const PosePublisher& publisher, bool extras)
    : publisher_(publisher), extras_(extras) {
  const std::uint64_t head = publisher.published();
  cursor_ = head > 0 ? head - 1 : 0;
}

PoseSubscription::Next PoseSubscription::next(std::string& out, std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    const bool closed = publisher_.counters().closed;
    const std::uint64_t head = publisher_.published();
    if (head > cursor_) {
      if (head - cursor_ > publisher_.slots() / 2) {
        skipped_ += head - 1 - cursor_;
        cursor_ = head - 1;
      }
      if (publisher_.read(cursor_, out, extras_) == PosePublisher::Read::kPose) {
        ++cursor_;
        ++delivered_;
        return Next::kPose;
      }
      continue;  // overwritten while read: the ring has moved on, so the next look jumps
    }
    if (closed) return Next::kClosed;
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) return Next::kTimeout;
    publisher_.wait_for(cursor_, std::chrono::duration_cast<std::chrono::milliseconds>(deadline - now) +
                                     std::chrono::milliseconds(1));
  }
}

}  // namespace magtrack
