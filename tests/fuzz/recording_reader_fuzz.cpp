// libFuzzer target: RecordingReader and RecordingReplay on arbitrary bytes.
//
// Input: the whole input is the file. Checks, besides the sanitizers (no crash, no overflow, no hang:
// libFuzzer's -timeout):
//  * a bad header is a magtrack::Error, nothing else escapes;
//  * every delivered chunk lies inside the input and within the size limit; the counters add up;
//  * header + delivered records + skipped + cut-off bytes account for the whole input;
//  * the replay hands out exactly the reader's bytes, in pieces of any size, and then kEnd.
#include <magtrack/error.hpp>
#include <magtrack/recording.hpp>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <vector>

namespace {

using namespace magtrack;

[[noreturn]] void fail(const char* what) {
  std::fprintf(stderr, "recording_reader_fuzz: %s\n", what);
  std::abort();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::span<const std::uint8_t> input(data, size);
  std::unique_ptr<RecordingReader> reader;
  try {
    reader = std::make_unique<RecordingReader>(input);
  } catch (const Error&) {
    return 0;  // a clear error for a bad header
  }
  std::vector<std::uint8_t> all;
  std::uint64_t chunks = 0;
  RecordingChunk c;
  while (reader->next(c)) {
    if (c.bytes.empty() || c.bytes.size() > kRecordingMaxChunkBytes) fail("chunk size");
    if (c.bytes.data() < data || c.bytes.data() + c.bytes.size() > data + size) fail("chunk outside the input");
    if (c.file_offset + 20 > size || data + c.file_offset + 20 != c.bytes.data()) fail("chunk offset");
    all.insert(all.end(), c.bytes.begin(), c.bytes.end());
    ++chunks;
  }
  const RecordingReadStats& s = reader->stats();
  if (!s.finished || reader->next(c)) fail("did not stay finished");
  if (s.chunks != chunks || s.bytes != all.size()) fail("counters disagree with the chunks");
  if (s.truncated_tail != (s.tail_bytes > 0)) fail("tail flag and bytes disagree");
  if (s.clean() && (s.damaged_regions != 0 || s.truncated_tail)) fail("clean but damaged");
  if (s.damaged_bytes + s.tail_bytes + s.bytes > size) fail("more bytes accounted than input");

  // The replay, with read sizes from the input's first bytes.
  RecordingReplay replay(std::make_unique<RecordingReader>(input), "rec:fuzz");
  std::vector<std::uint8_t> replayed;
  std::uint8_t buf[300];
  for (std::size_t i = 0;; ++i) {
    const std::size_t n = 1 + (size > 0 ? data[i % size] : 0) % sizeof buf;
    const ReadResult r = replay.read(std::span<std::uint8_t>(buf, n), std::chrono::microseconds(0));
    if (r.status == ReadStatus::kEnd) break;
    if (r.status != ReadStatus::kData || r.bytes == 0 || r.bytes > n) fail("replay status");
    replayed.insert(replayed.end(), buf, buf + r.bytes);
    if (replayed.size() > all.size()) fail("replay hands out more than the reader");
  }
  if (replayed != all) fail("replay differs from the reader");
  if (replay.counters().bytes_read != all.size()) fail("replay counters");
  return 0;
}
