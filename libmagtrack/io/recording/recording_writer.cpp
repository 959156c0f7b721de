// RecordingWriter and the file sink (format: recording_format.hpp, docs/recording.md).
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstring>
#include <utility>

#include "crc32c.hpp"
#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "magtrack/frame_decoder.hpp"
#include "magtrack/recording.hpp"
#include "recording_format.hpp"

namespace magtrack {
namespace {

using namespace detail;

class FileSink final : public RecordingSink {
 public:
  FileSink(const std::filesystem::path& path, Overwrite overwrite)
      : path_(path.string()), fd_(open_output_file(path, overwrite, "recording")) {}
  ~FileSink() override {
    if (fd_ >= 0) ::close(fd_);
  }
  FileSink(const FileSink&) = delete;
  FileSink& operator=(const FileSink&) = delete;

  std::size_t write(std::span<const std::uint8_t> bytes, std::string* error) noexcept override {
    std::size_t done = 0;
    while (done < bytes.size()) {
      const ssize_t n = ::write(fd_, bytes.data() + done, bytes.size() - done);
      if (n < 0) {
        if (errno == EINTR) continue;
        if (error != nullptr) *error = std::strerror(errno);
        return done;
      }
      if (n == 0) {
        if (error != nullptr) *error = "the file accepts no more bytes";
        return done;
      }
      done += static_cast<std::size_t>(n);
    }
    return done;
  }
  bool sync(std::string* error) noexcept override {
    if (::fsync(fd_) == 0 || errno == EINVAL || errno == EROFS) return true;  // EINVAL: pipes, /dev/null
    if (error != nullptr) *error = std::strerror(errno);
    return false;
  }
  std::string description() const override { return path_; }

 private:
  std::string path_;
  int fd_ = -1;
};

void put_field(std::vector<std::uint8_t>& out, std::uint16_t tag, std::span<const std::uint8_t> value) {
  const std::size_t at = out.size();
  out.resize(at + 6 + value.size());
  put_u16(out.data() + at, tag);
  put_u32(out.data() + at + 2, static_cast<std::uint32_t>(value.size()));
  if (!value.empty()) std::memcpy(out.data() + at + 6, value.data(), value.size());
}
void put_text_field(std::vector<std::uint8_t>& out, std::uint16_t tag, const std::string& text) {
  if (text.empty()) return;
  put_field(out, tag, std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(text.data()), text.size()));
}
void put_u64_field(std::vector<std::uint8_t>& out, std::uint16_t tag, std::uint64_t v) {
  std::array<std::uint8_t, 8> b{};
  put_u64(b.data(), v);
  put_field(out, tag, b);
}

std::vector<std::uint8_t> encode_header(const RecordingMetadata& m) {
  std::vector<std::uint8_t> fields;
  put_text_field(fields, kFieldDeviceId, m.device_id);
  put_text_field(fields, kFieldTransport, m.transport);
  put_text_field(fields, kFieldGeometry, m.geometry_json);
  put_text_field(fields, kFieldCalibration, m.calibration_json);
  put_text_field(fields, kFieldSoftware, m.software);
  put_text_field(fields, kFieldNote, m.note);
  if (m.start_unix_ns != 0) put_u64_field(fields, kFieldStartUnixNs, static_cast<std::uint64_t>(m.start_unix_ns));
  if (m.start_steady_ns != 0) put_u64_field(fields, kFieldStartSteadyNs, m.start_steady_ns);
  if (m.starts_at_frame) {
    const std::array<std::uint8_t, 1> one{1};
    put_field(fields, kFieldStartsAtFrame, one);
  }
  if (fields.size() > kRecordingMaxHeaderBytes)
    throw Error("recording header: " + std::to_string(fields.size()) + " bytes of metadata, at most " +
                std::to_string(kRecordingMaxHeaderBytes) + " (geometry and calibration JSON are that large?)");
  std::vector<std::uint8_t> h(kHeaderFixedBytes + fields.size() + kCheckBytes);
  std::copy(kRecordingMagic.begin(), kRecordingMagic.end(), h.begin());
  put_u16(h.data() + 8, kRecordingVersionMajor);
  put_u16(h.data() + 10, kRecordingVersionMinor);
  put_u32(h.data() + 12, static_cast<std::uint32_t>(fields.size()));
  if (!fields.empty()) std::memcpy(h.data() + kHeaderFixedBytes, fields.data(), fields.size());
  const std::size_t body = kHeaderFixedBytes + fields.size();
  put_u32(h.data() + body, crc32c(std::span<const std::uint8_t>(h.data(), body)));
  return h;
}

}  // namespace

bool RecordingWriterOptions::IsValid(std::string* error) const {
  auto bad = [&](const char* why) {
    if (error != nullptr) *error = why;
    return false;
  };
  if (buffer_bytes < 4096 || buffer_bytes > (std::size_t{64} << 20))
    return bad("recording buffer_bytes must be 4 KiB .. 64 MiB");
  if (flush_interval.count() <= 0) return bad("recording flush_interval must be > 0 ms");
  return true;
}

std::unique_ptr<RecordingSink> open_recording_file(const std::filesystem::path& path, Overwrite overwrite) {
  return std::make_unique<FileSink>(path, overwrite);
}

RecordingWriter::RecordingWriter(const std::filesystem::path& path, const RecordingMetadata& metadata,
                                 RecordingWriterOptions options)
    : RecordingWriter(open_recording_file(path, options.overwrite), metadata, options) {}

RecordingWriter::RecordingWriter(std::unique_ptr<RecordingSink> sink, const RecordingMetadata& metadata,
                                 RecordingWriterOptions options)
    : sink_(std::move(sink)), options_(options) {
  std::string why;
  if (!sink_) throw Error("recording: no sink");
  if (!options_.IsValid(&why)) throw Error(why);
  const std::vector<std::uint8_t> header = encode_header(metadata);
  if (sink_->write(header, &why) != header.size())
    throw Error("cannot write the recording header to '" + sink_->description() + "': " + why, ErrorKind::kUnavailable);
  counters_.file_bytes += header.size();
  buffer_.resize(options_.buffer_bytes);
}

RecordingWriter::~RecordingWriter() { close(); }

std::string RecordingWriter::description() const { return sink_ ? sink_->description() : std::string("(none)"); }

void RecordingWriter::fail(std::string why) noexcept {
  if (failed_) return;
  failed_ = true;
  try {
    error_ = std::move(why);
  } catch (...) {
  }
}

bool RecordingWriter::flush() noexcept {
  if (failed_) return false;
  if (fill_ == 0) return true;
  std::string why;
  const std::size_t written = sink_->write(std::span<const std::uint8_t>(buffer_.data(), fill_), &why);
  counters_.file_bytes += written;
  bool ok = written == fill_;
  if (ok && options_.sync && !sink_->sync(&why)) ok = false;
  ++counters_.flushes;
  if (!ok) {
    // The records wholly written are in the file; the rest of the buffer is lost (a cut-off record at
    // the file's end, which the reader reports). Nothing is written after it, so the file stays a
    // readable prefix of the session.
    std::size_t at = 0;
    while (at + kRecordPrefixBytes <= written) {
      const std::size_t size = kRecordOverhead + get_u32(buffer_.data() + at + 4);
      if (at + size > written) break;
      if (static_cast<char>(buffer_[at + 3]) == kRecordChunk) {
        --buffered_chunks_;
        buffered_bytes_ -= size - kRecordOverhead;
      }
      at += size;
    }
    if (written == fill_) {  // all written, the sync failed: nothing is known to be lost
      buffered_chunks_ = buffered_bytes_ = 0;
    }
    counters_.lost_chunks += buffered_chunks_;
    counters_.lost_bytes += buffered_bytes_;
    try {
      fail("writing '" + sink_->description() + "' failed: " + why);
    } catch (...) {
      fail("write failed");
    }
  }
  fill_ = 0;
  buffered_chunks_ = buffered_bytes_ = 0;
  oldest_ns_ = 0;
  return ok;
}

bool RecordingWriter::append_record(char type, std::span<const std::uint8_t> payload, std::uint64_t time_ns) noexcept {
  const bool chunk = type == kRecordChunk;
  auto lost = [&] {
    if (chunk) {
      ++counters_.lost_chunks;
      counters_.lost_bytes += payload.size();
    }
    return false;
  };
  const std::size_t need = kRecordOverhead + payload.size();
  if (failed_ || (fill_ + need > buffer_.size() && !flush())) return lost();
  const std::uint64_t now = steady_now_ns();
  if (need > buffer_.size()) {
    // Larger than the whole buffer: written directly, in three pieces (the buffer is empty now).
    std::array<std::uint8_t, kRecordPrefixBytes> head{};
    put_record_head(head.data(), type, static_cast<std::uint32_t>(payload.size()), time_ns);
    std::array<std::uint8_t, kCheckBytes> check{};
    put_u32(check.data(), crc32c_update(crc32c(std::span<const std::uint8_t>(head.data(), kRecordHeadBytes)), payload));
    std::string why;
    std::size_t written = sink_->write(head, &why);
    if (written == head.size()) written += sink_->write(payload, &why);
    if (written == head.size() + payload.size()) written += sink_->write(check, &why);
    counters_.file_bytes += written;
    if (written != need) {
      fail("writing '" + sink_->description() + "' failed: " + why);
      return lost();
    }
    return true;
  }
  std::uint8_t* p = buffer_.data() + fill_;
  put_record_head(p, type, static_cast<std::uint32_t>(payload.size()), time_ns);
  if (!payload.empty()) std::memcpy(p + kRecordPrefixBytes, payload.data(), payload.size());
  put_u32(p + kRecordPrefixBytes + payload.size(),
          crc32c_update(crc32c(std::span<const std::uint8_t>(p, kRecordHeadBytes)),
                        std::span<const std::uint8_t>(p + kRecordPrefixBytes, payload.size())));
  fill_ += need;
  if (chunk) {
    ++buffered_chunks_;
    buffered_bytes_ += payload.size();
  }
  if (oldest_ns_ == 0) oldest_ns_ = now;
  // A failed flush counts the buffered chunks (this one included) as lost.
  if (fill_ == buffer_.size() ||
      now - oldest_ns_ >= static_cast<std::uint64_t>(options_.flush_interval.count()) * 1'000'000u)
    return flush();
  return true;
}

bool RecordingWriter::add(std::span<const std::uint8_t> bytes, std::uint64_t receive_time_ns) noexcept {
  if (closed_) {
    fail("add() after close()");
    return false;
  }
  while (!bytes.empty()) {
    const std::span<const std::uint8_t> part = bytes.first(std::min(bytes.size(), kRecordingMaxChunkBytes));
    bytes = bytes.subspan(part.size());
    ++counters_.chunks;
    counters_.bytes += part.size();
    append_record(kRecordChunk, part, receive_time_ns);
  }
  return !failed_;
}

bool RecordingWriter::add_event(std::string_view text, std::uint64_t time_ns) noexcept {
  if (closed_ || failed_) return false;
  const std::size_t n = std::min(text.size(), kRecordingMaxEventBytes);
  ++counters_.events;
  return append_record(kRecordEvent,
                       std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(text.data()), n), time_ns);
}

bool RecordingWriter::poll() noexcept {
  if (failed_) return false;
  if (fill_ != 0 && steady_now_ns() - oldest_ns_ >= static_cast<std::uint64_t>(options_.flush_interval.count()) * 1'000'000u)
    return flush();
  return true;
}

bool RecordingWriter::close() noexcept {
  if (closed_) return close_ok_;
  closed_ = true;
  if (!failed_) {
    std::array<std::uint8_t, kEndPayloadBytes> end{};
    put_u64(end.data(), counters_.chunks);
    put_u64(end.data() + 8, counters_.bytes);
    if (append_record(kRecordEnd, end, steady_now_ns()) && flush()) {
      std::string why;
      if (!sink_->sync(&why)) fail("syncing '" + sink_->description() + "' failed: " + why);
    }
  }
  close_ok_ = !failed_ && counters_.lost_chunks == 0;
  return close_ok_;
}

}  // namespace magtrack
