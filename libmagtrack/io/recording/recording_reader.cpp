// RecordingReader (format: recording_format.hpp, docs/recording.md). Standard library and POSIX only: the fuzz
// target (tests/fuzz/recording_reader_fuzz.cpp) compiles this file alone.
//
// After the header nothing throws: next() walks the records; a record whose head is damaged starts a scan
// for the next valid head (linear: only 20-byte heads are checked while scanning), a record with a good
// head and a damaged payload is skipped whole, and a record cut off by the end of the file is the
// truncated tail.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <utility>

#include "magtrack/error.hpp"
#include "magtrack/recording.hpp"
#include "recording_format.hpp"

namespace magtrack {

using namespace detail;

// A sliding window over the file (or the whole of a memory buffer). data() stays valid until the next
// ensure().
struct RecordingReader::Window {
  const std::uint8_t* mem = nullptr;  // memory mode
  std::size_t mem_size = 0;
  std::FILE* file = nullptr;          // file mode
  std::vector<std::uint8_t> buf;
  std::size_t begin = 0, end = 0;
  bool eof = false;
  std::uint64_t offset = 0;           // file offset of data()[0]
  std::uint64_t total_read = 0;

  ~Window() {
    if (file != nullptr) std::fclose(file);
  }
  const std::uint8_t* data() const noexcept { return file != nullptr ? buf.data() + begin : mem + begin; }
  std::size_t available() const noexcept { return file != nullptr ? end - begin : mem_size - begin; }
  void consume(std::size_t n) noexcept {
    begin += n;
    offset += n;
  }
  // True when at least n bytes are available (reading more from the file as needed).
  bool ensure(std::size_t n) noexcept {
    if (available() >= n) return true;
    if (file == nullptr || eof) return false;
    if (begin > 0) {
      std::memmove(buf.data(), buf.data() + begin, end - begin);
      end -= begin;
      begin = 0;
    }
    try {
      if (buf.size() < n) buf.resize(std::max(n, buf.size() * 2));
    } catch (...) {
      return false;
    }
    while (end < n && !eof) {
      const std::size_t got = std::fread(buf.data() + end, 1, buf.size() - end, file);
      end += got;
      total_read += got;
      if (got == 0) eof = true;  // end of file or a read error: either way nothing more comes
    }
    return end >= n;
  }
};

namespace {

std::string hex_prefix(const std::uint8_t* p, std::size_t n) {
  static const char* digits = "0123456789abcdef";
  std::string s;
  for (std::size_t i = 0; i < n && i < 8; ++i) {
    if (i != 0) s += ' ';
    s += digits[p[i] >> 4];
    s += digits[p[i] & 15u];
  }
  return s;
}

}  // namespace

RecordingReader::RecordingReader(const std::filesystem::path& path) : window_(std::make_unique<Window>()) {
  source_name_ = path.string();
  // Only a regular file: a recording is read with seeks, and a FIFO would block the open (O_NONBLOCK).
  const int fd = ::open(source_name_.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY);
  if (fd < 0) throw Error("cannot open recording '" + source_name_ + "': " + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    ::close(fd);
    throw Error("recording '" + source_name_ + "': not a regular file (a pipe or a device: give the file, or read a "
                "stream of raw bytes with file:)");
  }
  window_->file = ::fdopen(fd, "rb");
  if (window_->file == nullptr) {
    const int err = errno;
    ::close(fd);
    throw Error("cannot open recording '" + source_name_ + "': " + std::strerror(err));
  }
  window_->buf.resize(256 * 1024);
  read_header();
}

RecordingReader::RecordingReader(std::span<const std::uint8_t> bytes) : window_(std::make_unique<Window>()) {
  source_name_ = "(memory)";
  window_->mem = bytes.data();
  window_->mem_size = bytes.size();
  read_header();
}

RecordingReader::~RecordingReader() = default;
RecordingReader::RecordingReader(RecordingReader&&) noexcept = default;
RecordingReader& RecordingReader::operator=(RecordingReader&&) noexcept = default;

void RecordingReader::read_header() {
  Window& w = *window_;
  const std::string where = "recording '" + source_name_ + "': ";
  w.ensure(kHeaderFixedBytes);
  const std::size_t have = w.available();
  if (have < kRecordingMagic.size() ||
      !std::equal(kRecordingMagic.begin(), kRecordingMagic.end(), w.data())) {
    if (have == 0) throw Error(where + "the file is empty; it is no recording");
    const bool frames = std::find(w.data(), w.data() + have, std::uint8_t{0xFF}) != w.data() + have;
    throw Error(where + "not a magtrack recording (it starts with " + hex_prefix(w.data(), have) + ")" +
                (frames ? "; a raw byte stream of frames is read with file:PATH" : "") +
                "; recordings are made with 'magtrack-cli record' (docs/recording.md)");
  }
  if (have < kHeaderFixedBytes) throw Error(where + "the header is cut off (" + std::to_string(have) + " bytes)");
  const std::uint8_t* p = w.data();
  metadata_.version_major = get_u16(p + 8);
  metadata_.version_minor = get_u16(p + 10);
  const std::uint32_t length = get_u32(p + 12);
  if (metadata_.version_major == 0 || metadata_.version_major > kRecordingVersionMajor) {
    if (length <= kRecordingMaxHeaderBytes && w.ensure(kHeaderFixedBytes + length + kCheckBytes)) {
      const std::uint8_t* q = w.data();
      const bool header_ok = get_u32(q + kHeaderFixedBytes + length) ==
                             crc32c(std::span<const std::uint8_t>(q, kHeaderFixedBytes + length));
      if (header_ok)
        throw Error(where + "format version " + std::to_string(metadata_.version_major) + "." +
                    std::to_string(metadata_.version_minor) + "; this reader reads version " +
                    std::to_string(kRecordingVersionMajor) + ".x: use a newer magtrack");
    }
    throw Error(where + "the header is damaged (version " + std::to_string(metadata_.version_major) +
                " and its check do not agree)");
  }
  if (length > kRecordingMaxHeaderBytes)
    throw Error(where + "the header is damaged (it claims " + std::to_string(length) + " bytes of metadata)");
  const std::size_t header_bytes = kHeaderFixedBytes + length + kCheckBytes;
  if (!w.ensure(header_bytes))
    throw Error(where + "the header is cut off (the file has " + std::to_string(w.available()) +
                " bytes, the header needs " + std::to_string(header_bytes) + ")");
  p = w.data();
  if (get_u32(p + kHeaderFixedBytes + length) != crc32c(std::span<const std::uint8_t>(p, kHeaderFixedBytes + length)))
    throw Error(where + "the header is damaged (check mismatch); the recording's metadata cannot be trusted");
  std::size_t at = kHeaderFixedBytes;
  const std::size_t stop = kHeaderFixedBytes + length;
  while (at < stop) {
    if (stop - at < 6) throw Error(where + "the header is malformed (a field at byte " + std::to_string(at) + " is cut off)");
    const std::uint16_t tag = get_u16(p + at);
    const std::uint32_t n = get_u32(p + at + 2);
    if (n > stop - at - 6)
      throw Error(where + "the header is malformed (field " + std::to_string(tag) + " overruns the header)");
    const char* text = reinterpret_cast<const char*>(p + at + 6);
    switch (tag) {
      case kFieldDeviceId: metadata_.device_id.assign(text, n); break;
      case kFieldTransport: metadata_.transport.assign(text, n); break;
      case kFieldGeometry: metadata_.geometry_json.assign(text, n); break;
      case kFieldCalibration: metadata_.calibration_json.assign(text, n); break;
      case kFieldSoftware: metadata_.software.assign(text, n); break;
      case kFieldNote: metadata_.note.assign(text, n); break;
      case kFieldStartUnixNs:
      case kFieldStartSteadyNs:
        if (n != 8) throw Error(where + "the header is malformed (field " + std::to_string(tag) + " is not 8 bytes)");
        if (tag == kFieldStartUnixNs)
          metadata_.start_unix_ns = static_cast<std::int64_t>(get_u64(p + at + 6));
        else
          metadata_.start_steady_ns = get_u64(p + at + 6);
        break;
      case kFieldStartsAtFrame:
        if (n != 1 || p[at + 6] > 1)
          throw Error(where + "the header is malformed (field " + std::to_string(tag) + " is not one byte 0 or 1)");
        metadata_.starts_at_frame = p[at + 6] == 1;
        break;
      default: ++metadata_.unknown_fields; break;
    }
    at += 6 + n;
  }
  w.consume(header_bytes);
}

void RecordingReader::finish_tail(std::uint64_t remaining) noexcept {
  if (remaining > 0) {
    stats_.truncated_tail = true;
    stats_.tail_bytes = remaining;
    stats_.end_record = false;
  }
  window_->consume(static_cast<std::size_t>(remaining));
  stats_.finished = true;
}

// At a byte that starts no valid record: skips to the next valid record head, counting the skipped run as
// one damaged region. A run that reaches the end of the file ends the reading; when its last bytes could
// be the start of a record that was cut off, those are the truncated tail.
void RecordingReader::skip_damage() noexcept {
  Window& w = *window_;
  const std::uint64_t start = w.offset;
  auto count_region = [&] {
    const std::uint64_t n = w.offset - start;
    if (n == 0) return;
    if (stats_.damaged_regions == 0) stats_.first_damage_offset = start;
    ++stats_.damaged_regions;
    stats_.damaged_bytes += n;
  };
  w.consume(1);
  for (;;) {
    if (!w.ensure(1)) {
      count_region();
      stats_.finished = true;
      return;
    }
    const std::uint8_t* p = w.data();
    const void* m = std::memchr(p, 'M', w.available());
    if (m == nullptr) {
      w.consume(w.available());
      continue;
    }
    w.consume(static_cast<std::size_t>(static_cast<const std::uint8_t*>(m) - p));
    if (!w.ensure(kRecordPrefixBytes)) {
      // Fewer bytes left than a head: a cut-off record when they start like one.
      const std::size_t left = w.available();
      const char tag[3] = {'M', 'T', 'R'};
      if (std::memcmp(w.data(), tag, std::min<std::size_t>(left, 3)) == 0) {
        count_region();
        finish_tail(left);
        return;
      }
      w.consume(1);
      continue;
    }
    if (valid_record_head(w.data())) {
      count_region();
      return;
    }
    w.consume(1);
  }
}

bool RecordingReader::next(RecordingChunk& chunk) noexcept {
  Window& w = *window_;
  while (!stats_.finished) {
    if (!w.ensure(kRecordPrefixBytes)) {
      const std::size_t left = w.available();
      const char tag[3] = {'M', 'T', 'R'};
      if (left == 0) {
        stats_.finished = true;
      } else if (std::memcmp(w.data(), tag, std::min<std::size_t>(left, 3)) == 0) {
        finish_tail(left);
      } else {
        skip_damage();
      }
      continue;
    }
    if (!valid_record_head(w.data())) {
      skip_damage();
      continue;
    }
    const std::uint32_t n = get_u32(w.data() + 4);
    const std::size_t size = kRecordOverhead + n;
    if (!w.ensure(size)) {  // a good head whose record the end of the file cuts off
      finish_tail(w.available());
      continue;
    }
    const std::uint8_t* p = w.data();
    const std::uint32_t check = crc32c_update(crc32c(std::span<const std::uint8_t>(p, kRecordHeadBytes)),
                                              std::span<const std::uint8_t>(p + kRecordPrefixBytes, n));
    if (check != get_u32(p + kRecordPrefixBytes + n)) {
      // The head is good (its own check agrees), the payload is not: skip the record whole.
      if (stats_.damaged_regions == 0) stats_.first_damage_offset = w.offset;
      ++stats_.damaged_regions;
      stats_.damaged_bytes += size;
      w.consume(size);
      continue;
    }
    const char type = static_cast<char>(p[3]);
    const std::uint64_t time_ns = get_u64(p + 8);
    const std::uint64_t offset = w.offset;
    w.consume(size);
    if (type == kRecordEnd) {
      stats_.end_record = true;
      stats_.recorded_chunks = get_u64(p + kRecordPrefixBytes);
      stats_.recorded_bytes = get_u64(p + kRecordPrefixBytes + 8);
      continue;
    }
    stats_.end_record = false;  // an end record counts only when it is the last
    if (type == kRecordChunk) {
      if (n == 0) continue;
      chunk.receive_time_ns = time_ns;
      chunk.bytes = std::span<const std::uint8_t>(p + kRecordPrefixBytes, n);
      chunk.file_offset = offset;
      ++stats_.chunks;
      stats_.bytes += n;
      stats_.file_bytes = w.file != nullptr ? w.total_read : w.mem_size;
      return true;
    }
    if (type == kRecordEvent) {
      ++stats_.events;
      if (events_.size() < 1000) {
        try {
          events_.push_back({time_ns, std::string(reinterpret_cast<const char*>(p + kRecordPrefixBytes), n)});
        } catch (...) {
        }
      }
      continue;
    }
    ++stats_.unknown_records;
  }
  stats_.file_bytes = w.file != nullptr ? w.total_read : w.mem_size;
  return false;
}

std::string RecordingReadStats::describe() const {
  std::string s = std::to_string(chunks) + " chunks, " + std::to_string(bytes) + " bytes";
  if (events != 0) s += ", " + std::to_string(events) + " events";
  if (clean()) return s + "; complete (closed by its writer, every check good)";
  if (damaged_regions != 0)
    s += "; DAMAGED: " + std::to_string(damaged_regions) + " region(s), " + std::to_string(damaged_bytes) +
         " bytes skipped (first at byte " + std::to_string(first_damage_offset) + ")";
  if (truncated_tail)
    s += "; TRUNCATED: the file ends inside a record (" + std::to_string(tail_bytes) +
         " bytes lost; the writer was interrupted or the disk was full)";
  else if (!end_record && finished)
    s += "; no end record (the writer did not close the file: interrupted, or still being written)";
  if (counts_disagree())
    s += "; INCOMPLETE: the end record counts " + std::to_string(recorded_chunks) + " chunks, " +
         std::to_string(recorded_bytes) + " bytes, the file holds " + std::to_string(chunks) + " chunks, " +
         std::to_string(bytes) + " bytes (records were cut out, or the writer lost them)";
  if (unknown_records != 0) s += "; " + std::to_string(unknown_records) + " records of a newer version skipped";
  return s;
}

}  // namespace magtrack
