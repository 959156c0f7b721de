// Recordings: the raw byte stream of a session, exactly as it was received, with host timestamps and the
// device's identity (plus, optionally, the sensor geometry and the calibration), so that the session
// replays bit-for-bit. Format (versioned, little-endian, CRC-32C checks): docs/recording.md.
//
// * RecordingWriter: buffered; the buffer is written when it fills (options.buffer_bytes) or when its
//   oldest record is older than options.flush_interval (checked by add() and poll()). Records are whole
//   and checked, so a crash or a full disk loses at most the unwritten buffer and the file stays
//   readable: the reader delivers everything before the cut and reports the cut.
// * RecordingReader: a damaged or missing header is a magtrack::Error that says what is wrong. After the
//   header it never throws: a damaged record is skipped up to the next good one (counted, with its
//   offset), a cut-off tail is counted and reported, and everything good is delivered.
// * RecordingReplay: a Transport that hands out the recorded chunks with their recorded receive times,
//   as fast as possible or paced by the recorded timestamps ("rec:PATH", see file_transport.hpp).
//
// The reader and the replay need nothing but the C++ standard library (the fuzz target compiles them
// alone). The geometry and the calibration are kept as the JSON texts they were given as; parse them with
// SensorArray::from_json and the calibration file API.
#pragma once

#include "magtrack/export.hpp"

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/files.hpp"
#include "magtrack/transport.hpp"

namespace magtrack {

inline constexpr std::uint16_t kRecordingVersionMajor = 1;  // readers refuse a newer major version
inline constexpr std::uint16_t kRecordingVersionMinor = 1;  // newer minor versions only add fields/records
inline constexpr std::size_t kRecordingMaxChunkBytes = std::size_t{1} << 20;  // payload of one chunk record
inline constexpr std::size_t kRecordingMaxEventBytes = 4096;                  // text of one event record
inline constexpr std::size_t kRecordingMaxHeaderBytes = std::size_t{16} << 20;  // header metadata

// What the header says about the session. Every field is optional (empty / 0 when unknown).
struct MAGTRACK_EXPORT RecordingMetadata {
  std::string device_id;         // the device's reply to `id` (docs/protocol.md), when it was asked
  std::string transport;         // Transport::description() of the source, e.g. "usb 1209:4d54 serial ..."
  std::string geometry_json;     // SensorArray::to_json() (docs/geometry.md)
  std::string calibration_json;  // a calibration file's text (docs/calibration.md)
  std::string software;          // what wrote the file, e.g. "magtrack-cli 0.4.0"
  std::string note;              // free text from the user
  // The first recorded byte begins a frame (the recorder opened the device and sent `start` itself, or
  // the source is a simulator), so a decoder may take the bytes before the first 0xFF as a frame
  // (DecoderOptions::aligned_start). False when unknown (e.g. a raw capture; every 1.0 file): then
  // they are the tail of a frame that began before the recording and must be discarded. Since 1.1.
  bool starts_at_frame = false;
  std::int64_t start_unix_ns = 0;     // wall clock (UTC, ns since 1970) when the recording began
  std::uint64_t start_steady_ns = 0;  // the steady clock (steady_now_ns()) at that moment: the chunk
                                      // times are on that clock, so unix time = start_unix_ns +
                                      // (receive_time_ns - start_steady_ns)
  std::uint16_t version_major = kRecordingVersionMajor;  // as read (ignored by the writer)
  std::uint16_t version_minor = kRecordingVersionMinor;
  std::size_t unknown_fields = 0;  // header fields of a newer minor version, skipped by this reader
};

// ---------------------------------------------------------------------------------------------------
// Writing.

struct MAGTRACK_EXPORT RecordingWriterOptions {
  std::size_t buffer_bytes = 64 * 1024;  // buffer size; flushed when full (4 KiB .. 64 MiB)
  // The longest a record waits in the buffer before it is written (checked by add() and poll()), > 0.
  std::chrono::milliseconds flush_interval{200};
  bool sync = false;  // fsync after every flush (survives a power cut too; slower)
  // An existing recording at the path is replaced only with kReplace (magtrack/files.hpp).
  Overwrite overwrite = Overwrite::kRefuse;

  bool IsValid(std::string* error = nullptr) const;
};

// Where a writer's bytes go (a file by default; tests use sinks that fail).
class MAGTRACK_EXPORT RecordingSink {
 public:
  virtual ~RecordingSink() = default;
  // Writes `bytes`; returns how many were written: all, or fewer with the reason in *error (e.g. "No
  // space left on device").
  virtual std::size_t write(std::span<const std::uint8_t> bytes, std::string* error) noexcept = 0;
  // Makes the written bytes durable (fsync); true when there is nothing to do.
  virtual bool sync(std::string* error) noexcept = 0;
  virtual std::string description() const = 0;
};

// Creates `path` for writing (an existing file only with kReplace; magtrack/files.hpp open_output_file).
// Throws magtrack::Error when it cannot, saying why.
MAGTRACK_EXPORT std::unique_ptr<RecordingSink> open_recording_file(const std::filesystem::path& path,
                                                                   Overwrite overwrite = Overwrite::kRefuse);

struct MAGTRACK_EXPORT RecordingWriterCounters {
  std::uint64_t chunks = 0;         // chunk records accepted by add()
  std::uint64_t bytes = 0;          // their payload bytes
  std::uint64_t events = 0;
  std::uint64_t flushes = 0;        // buffer writes
  std::uint64_t file_bytes = 0;     // bytes the sink took (header and records)
  std::uint64_t lost_chunks = 0;    // chunks not (or not wholly) written because the sink failed: the
                                    // failed buffer's records that did not fit, and all chunks after it
  std::uint64_t lost_bytes = 0;     // their payload bytes
};

class MAGTRACK_EXPORT RecordingWriter {
 public:
  // Writes the header at once. Throws magtrack::Error for invalid options, metadata too large, or a
  // header the sink refuses.
  RecordingWriter(std::unique_ptr<RecordingSink> sink, const RecordingMetadata& metadata,
                  RecordingWriterOptions options = {});
  RecordingWriter(const std::filesystem::path& path, const RecordingMetadata& metadata,
                  RecordingWriterOptions options = {});
  ~RecordingWriter();  // close(); a failure is then only in the counters
  RecordingWriter(const RecordingWriter&) = delete;
  RecordingWriter& operator=(const RecordingWriter&) = delete;

  // Appends one chunk as received (split into records of kRecordingMaxChunkBytes when larger; empty
  // chunks are ignored). False once the recording has failed (error() says why); never throws, no
  // allocation (the buffer is allocated once).
  bool add(std::span<const std::uint8_t> bytes, std::uint64_t receive_time_ns) noexcept;
  // A short note in the stream (e.g. "disconnected", "reconnected"), at most kRecordingMaxEventBytes.
  bool add_event(std::string_view text, std::uint64_t time_ns) noexcept;
  // Writes the buffer when its oldest record has waited flush_interval; call it when no data arrives.
  bool poll() noexcept;
  bool flush() noexcept;
  // Writes the end record and flushes (and syncs). False when anything was lost. Further calls return the
  // same; add() after close() fails.
  bool close() noexcept;

  bool failed() const noexcept { return failed_; }
  const std::string& error() const noexcept { return error_; }  // why it failed ("" while fine)
  const RecordingWriterCounters& counters() const noexcept { return counters_; }
  std::string description() const;

 private:
  bool append_record(char type, std::span<const std::uint8_t> payload, std::uint64_t time_ns) noexcept;
  void fail(std::string why) noexcept;

  std::unique_ptr<RecordingSink> sink_;
  RecordingWriterOptions options_;
  std::vector<std::uint8_t> buffer_;
  std::size_t fill_ = 0;
  std::uint64_t buffered_chunks_ = 0, buffered_bytes_ = 0;  // in buffer_, lost when the sink fails
  std::uint64_t oldest_ns_ = 0;  // steady time of the oldest unwritten record (0: buffer empty)
  bool failed_ = false;
  bool closed_ = false;
  bool close_ok_ = false;
  std::string error_;
  RecordingWriterCounters counters_{};
};

// ---------------------------------------------------------------------------------------------------
// Reading.

struct MAGTRACK_EXPORT RecordingChunk {
  std::uint64_t receive_time_ns = 0;
  std::span<const std::uint8_t> bytes;  // valid until the next next() call
  std::uint64_t file_offset = 0;        // of the record
};

struct MAGTRACK_EXPORT RecordedEvent {
  std::uint64_t time_ns = 0;
  std::string text;
};

struct MAGTRACK_EXPORT RecordingReadStats {
  std::uint64_t chunks = 0;              // chunk records delivered
  std::uint64_t bytes = 0;               // their payload bytes
  std::uint64_t events = 0;
  std::uint64_t unknown_records = 0;     // good records of a type this reader does not know (skipped)
  std::uint64_t damaged_regions = 0;     // runs of bytes that were no good record, skipped
  std::uint64_t damaged_bytes = 0;       // their total length
  std::uint64_t first_damage_offset = 0;  // file offset of the first damaged region
  bool truncated_tail = false;           // the file ends inside a record (a cut: crash, full disk, copy)
  std::uint64_t tail_bytes = 0;          // bytes of that incomplete record (not delivered)
  bool end_record = false;               // the writer closed the file (end record is last)
  bool finished = false;                 // next() has returned false
  std::uint64_t file_bytes = 0;          // bytes read from the file (header included)
  std::uint64_t recorded_chunks = 0;     // as stated by the end record (0 without one)
  std::uint64_t recorded_bytes = 0;

  // The end record's counts disagree with what the file holds: records were cut out (or lost by the
  // writer), though every check that remains is good.
  bool counts_disagree() const noexcept {
    return end_record && (recorded_chunks != chunks || recorded_bytes != bytes);
  }
  // Nothing damaged, nothing cut off or missing, closed by its writer.
  bool clean() const noexcept { return end_record && damaged_regions == 0 && !truncated_tail && !counts_disagree(); }
  // One line for people: "1200 chunks, 63600 bytes; clean" or what was wrong and where.
  std::string describe() const;
};

class MAGTRACK_EXPORT RecordingReader {
 public:
  // Opens and reads the header. Throws magtrack::Error: cannot open; not a recording (with what the
  // file starts with); a newer major version; header cut off or damaged (check mismatch).
  explicit RecordingReader(const std::filesystem::path& path);
  // Reads from memory that outlives the reader (tests, fuzzing). Same errors.
  explicit RecordingReader(std::span<const std::uint8_t> bytes);
  ~RecordingReader();
  RecordingReader(RecordingReader&&) noexcept;
  RecordingReader& operator=(RecordingReader&&) noexcept;

  const RecordingMetadata& metadata() const noexcept { return metadata_; }
  // The next chunk, or false at the end of the file (clean or not: see stats()). Never throws.
  bool next(RecordingChunk& chunk) noexcept;
  const RecordingReadStats& stats() const noexcept { return stats_; }
  // Event records read so far (at most 1000 are kept; the count is in stats().events).
  const std::vector<RecordedEvent>& events() const noexcept { return events_; }
  std::string description() const { return source_name_; }

 private:
  struct Window;  // buffered file or memory view
  void read_header();
  void finish_tail(std::uint64_t remaining) noexcept;
  void skip_damage() noexcept;

  std::unique_ptr<Window> window_;
  std::string source_name_;
  RecordingMetadata metadata_;
  RecordingReadStats stats_{};
  std::vector<RecordedEvent> events_;
};

// ---------------------------------------------------------------------------------------------------
// Replay.

struct MAGTRACK_EXPORT ReplayOptions {
  bool realtime = false;  // pace by the recorded timestamps; false: as fast as the reader asks
  double speed = 1.0;     // with realtime: replay this many times faster than recorded (> 0)
  // With realtime: the longest wait for one chunk. A recorded time that jumps further ahead (a clock
  // step, a damaged or edited file) is waited for this long only; the rest is skipped and counted.
  std::chrono::milliseconds max_wait{2000};
  bool IsValid(std::string* error = nullptr) const;
};

// The recorded chunks, in order, each with its recorded receive time (a read() with a smaller buffer gets
// a chunk in pieces, all with that time). kEnd after the last chunk. Read-only: write() throws. The
// counters' bytes_dropped are the damaged and cut-off bytes the reader skipped.
class MAGTRACK_EXPORT RecordingReplay final : public Transport {
 public:
  explicit RecordingReplay(const std::filesystem::path& path, ReplayOptions options = {});  // see RecordingReader
  RecordingReplay(std::unique_ptr<RecordingReader> reader, std::string description, ReplayOptions options = {});

  ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept override;
  void write(std::span<const std::uint8_t> bytes) override;
  std::string description() const override { return description_; }
  TransportCounters counters() const override;
  bool writable() const override { return false; }

  const RecordingReader& reader() const noexcept { return *reader_; }
  const RecordingMetadata& metadata() const noexcept { return reader_->metadata(); }

 private:
  std::unique_ptr<RecordingReader> reader_;
  std::string description_;
  ReplayOptions options_;
  RecordingChunk chunk_{};
  std::size_t used_ = 0;   // bytes of chunk_ handed out
  bool have_chunk_ = false;
  bool ended_ = false;
  bool paced_start_ = false;
  std::uint64_t first_time_ns_ = 0;   // recorded time of the first chunk
  std::uint64_t wall_start_ns_ = 0;   // steady time it was handed out
  std::uint64_t skipped_ns_ = 0;      // recorded time not waited for (jumps beyond max_wait)
  std::uint64_t waits_capped_ = 0;
  std::uint64_t bytes_read_ = 0;
};

}  // namespace magtrack
