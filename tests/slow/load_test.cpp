// Load: magtrack-cli tracks a 2,000,000-frame recording with 1 % of its frames corrupted on the wire in
// bounded memory (peak RSS of the process, from wait4, under 64 MB), and the accounting adds up: frames
// decoded + frames missing = frames in the recording, and no corrupted frame is accepted (every decoded
// frame equals the clean recording's frame of the same index, decoded in lockstep).
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <spawn.h>
#include <sys/resource.h>
#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "magtrack/frame_decoder.hpp"
#include "magtrack/recording.hpp"
#include "process.hpp"

extern char** environ;

namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

const std::string kCli = MAGTRACK_BINARY_DIR "/tools/magtrack-cli";
constexpr std::uint64_t kFrames = 2'000'000;
constexpr long kPeakRssLimitKiB = 64 * 1024;

struct Finished {
  int exit_code = -1;
  long peak_rss_kib = 0;
  std::string err;
};

// Runs magtrack-cli `args` (stdout to /dev/null, stderr to a file) and reports its own peak RSS.
Finished run_measured(const std::vector<std::string>& args, const fs::path& dir) {
  const fs::path err = dir / "stderr.txt";
  std::vector<std::string> argv{kCli};
  argv.insert(argv.end(), args.begin(), args.end());
  std::vector<char*> cargs;
  for (std::string& a : argv) cargs.push_back(a.data());
  cargs.push_back(nullptr);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addchdir_np(&fa, dir.c_str());
  posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_addopen(&fa, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&fa, 2, err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  pid_t pid = -1;
  Finished f;
  if (posix_spawn(&pid, cargs[0], &fa, nullptr, cargs.data(), environ) == 0) {
    int status = 0;
    rusage ru{};
    if (::wait4(pid, &status, 0, &ru) == pid) {
      f.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
      f.peak_rss_kib = ru.ru_maxrss;  // KiB on Linux
    }
  }
  posix_spawn_file_actions_destroy(&fa);
  f.err = magtrack::testing::slurp_file(err);
  return f;
}

// Reads a recording's frames one at a time (the decoder in lockstep with the reader).
class FrameStream {
 public:
  explicit FrameStream(const fs::path& path) : reader_(path), decoder_(options()) {}
  static magtrack::DecoderOptions options() {
    magtrack::DecoderOptions o;
    o.num_sensors = 8;
    o.aligned_start = true;  // a simulated recording starts at a frame (its header says so)
    return o;
  }
  // The next decoded frame, or nullptr at the end.
  const magtrack::RawFrame* next() {
    while (next_ == pending_.size()) {
      pending_.clear();
      next_ = 0;
      magtrack::RecordingChunk c;
      if (!reader_.next(c)) return nullptr;
      decoder_.feed(
          c.bytes, [&](const magtrack::RawFrame& f) { pending_.push_back(f); }, [](const magtrack::SequenceGap&) {});
    }
    return &pending_[next_++];
  }
  const magtrack::DecoderCounters& counters() const { return decoder_.counters(); }

 private:
  magtrack::RecordingReader reader_;
  magtrack::FrameDecoder decoder_;
  std::vector<magtrack::RawFrame> pending_;
  std::size_t next_ = 0;
};

TEST(Load, TwoMillionFramesWithOnePercentCorruptedInBoundedMemory) {
  // The ~200 MB of recordings go with the folder however the test ends.
  struct Scratch {
    fs::path dir = fs::temp_directory_path() / ("magtrack_load_test_" + std::to_string(::getpid()));
    Scratch() { fs::remove_all(dir), fs::create_directories(dir); }
    ~Scratch() { fs::remove_all(dir); }
  } scratch;
  const fs::path& dir = scratch.dir;
  const std::string frames = std::to_string(kFrames);
  Finished r = run_measured({"record", "--simulate", "--frames", frames, "--seed", "5", "-o", "clean.mtrec", "-q"}, dir);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = run_measured({"record", "--simulate", "--frames", frames, "--seed", "5", "--corrupt", "0.01", "-o", "bad.mtrec", "-q"},
                   dir);
  ASSERT_EQ(r.exit_code, 0) << r.err;

  // The tool: bounded memory over the whole run.
  r = run_measured({"track", "bad.mtrec", "--no-timing", "-o", "/dev/null"}, dir);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_LT(r.peak_rss_kib, kPeakRssLimitKiB) << "peak RSS " << r.peak_rss_kib << " KiB\n" << r.err;
  std::printf("magtrack-cli track, %llu frames: peak RSS %ld KiB (limit %ld KiB)\n",
              static_cast<unsigned long long>(kFrames), r.peak_rss_kib, kPeakRssLimitKiB);
  unsigned long long decoded = 0, rejected = 0, missing = 0;
  const std::size_t at = r.err.find("  decoder   ");
  ASSERT_NE(at, std::string::npos) << r.err;
  ASSERT_EQ(std::sscanf(r.err.c_str() + at, "  decoder   %llu frames decoded, %llu rejected", &decoded, &rejected), 2);
  const std::size_t m = r.err.find(" missing in ", at);
  ASSERT_NE(m, std::string::npos);
  const std::size_t start = r.err.rfind(", ", m);
  ASSERT_EQ(std::sscanf(r.err.c_str() + start, ", %llu missing", &missing), 1) << r.err.substr(at, 200);

  // The content, in lockstep with the clean recording of the same seed: frame i of the clean one has
  // the unwrapped sequence number i; every frame decoded from the corrupted one equals its namesake.
  FrameStream clean(dir / "clean.mtrec"), bad(dir / "bad.mtrec");
  std::uint64_t compared = 0, mismatched = 0, last_sequence = 0;
  const magtrack::RawFrame* c = clean.next();
  while (const magtrack::RawFrame* b = bad.next()) {
    while (c != nullptr && c->sequence < b->sequence) c = clean.next();
    ASSERT_NE(c, nullptr) << "a decoded frame beyond the clean recording, sequence " << b->sequence;
    ++compared;
    if (c->sequence != b->sequence || !std::equal(b->raw().begin(), b->raw().end(), c->raw().begin())) ++mismatched;
    last_sequence = b->sequence;
  }
  EXPECT_EQ(mismatched, 0u) << "corrupted frames accepted";
  EXPECT_EQ(compared, decoded);
  EXPECT_EQ(bad.counters().frames_accepted, decoded);
  EXPECT_EQ(bad.counters().frames_missing, missing);
  EXPECT_EQ(clean.counters().frames_accepted, kFrames);
  // Every frame is accounted for: decoded or counted missing. Frames after the last decoded one cannot
  // be counted missing (no later frame shows the gap): the sum falls short by exactly those.
  const std::uint64_t after_last = kFrames - 1 - last_sequence;
  EXPECT_EQ(decoded + missing + after_last, kFrames);
  EXPECT_LE(after_last, 2u);
  EXPECT_GT(rejected, kFrames / 200);  // about 1 % were corrupted, and rejected
}

}  // namespace
