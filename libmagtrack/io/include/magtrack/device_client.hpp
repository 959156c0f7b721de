// DeviceClient: the firmware's ASCII command set (docs/protocol.md, "Commands") over any writable
// Transport: sends one command line, waits a bounded time for its one reply line, and parses it.
//
// Replies stay recognisable while frames stream because a binary frame can never contain '\r'
// (every word's bytes are >= 0x40 or even) and always ends in 0xFF, while a reply line never contains
// 0xFF and ends in "\r\n". The client cuts the byte stream at 0xFF and at "\r\n": frames, ASCII data
// lines and anything else go to the stream sink (or are counted and dropped), a line starting with
// "ok" or "err" is the reply. Bytes still queued from before a command are drained first, so a late
// reply to an earlier, timed-out command is never taken for the answer to the next one.
//
// Errors: an "err ..." reply throws DeviceError (the device's reason in it); no reply in time, the
// stream ending, a disconnect or a reply that does not parse throw magtrack::Error saying which.
#pragma once

#include "magtrack/export.hpp"

#include <array>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/transport.hpp"

namespace magtrack {

// The device answered "err <reason>".
class MAGTRACK_EXPORT DeviceError : public Error {
 public:
  DeviceError(const std::string& command, const std::string& reason)
      : Error("device refused '" + command + "': " + reason), command_(command), reason_(reason) {}
  const std::string& command() const { return command_; }
  const std::string& reason() const { return reason_; }  // the text after "err "

 private:
  std::string command_, reason_;
};

struct MAGTRACK_EXPORT DeviceClientOptions {
  std::chrono::milliseconds reply_timeout{2000};   // per command; per chunk during an image download
  std::size_t max_segment = 4096;                  // longer runs without 0xFF or "\r\n" are garbage
  std::size_t max_image_bytes = std::size_t{1} << 20;  // a larger announced image is refused
  bool IsValid(std::string* error = nullptr) const {
    const bool ok = reply_timeout.count() > 0 && max_segment >= 512 && max_image_bytes > 0;
    if (!ok && error != nullptr) *error = "reply_timeout must be > 0, max_segment >= 512, max_image_bytes > 0";
    return ok;
  }
};

struct MAGTRACK_EXPORT DeviceIdentity {
  std::string firmware;  // "magtrack-fw"
  std::string version;   // "0.1.0"
  std::string board;     // "stm32f405", "sim"
  std::size_t num_sensors = 0;
};

struct MAGTRACK_EXPORT DeviceSensorMap {
  std::uint32_t map = 0;  // bit b: a sensor answered on bus b
  std::size_t num_sensors = 0;
};

struct MAGTRACK_EXPORT DeviceStatus {
  std::uint64_t frames = 0, sensor_failures = 0, transport_full = 0, clamped = 0;
  std::uint32_t last_errors = 0;  // bus mask of the last failure
  unsigned rate = 0;              // Sa/s
  std::optional<bool> recording;  // a calibration recording is running (absent from older firmware)
  // Reported by firmware 0.1.0 builds from the fw-silicon work on; absent from older replies.
  std::optional<std::uint64_t> overruns;       // task runs the board's scheduler skipped (it was behind)
  std::optional<std::uint64_t> worst_task_us;  // longest single task run on the board
  std::optional<std::uint64_t> data_overruns;  // sensor measurements lost (IST8308 STAT DOR)
};

// `cal`: the calibration recording in the EEPROM.
struct MAGTRACK_EXPORT CalibrationStatus {
  unsigned count = 0;           // records
  std::size_t num_sensors = 0;      // K
  std::uint32_t map = 0;
  unsigned range_ut = 0;        // 200 or 500
  unsigned rate = 0;            // Sa/s
  std::optional<double> temperature_c;  // at the start of the recording, if the board measured it
};

// `read`: one measurement, binary frame or ASCII line, whichever format is set.
struct MAGTRACK_EXPORT OneShotReading {
  unsigned seq = 0;
  std::vector<std::int16_t> counts;  // x0 y0 z0 x1 ... (3K)
  std::vector<std::uint8_t> bytes;   // as received (the frame with its 0xFF, or the line)
  bool ascii = false;
};

// Parsers of the reply texts (after "ok "), public for tests and tools. Throw magtrack::Error.
MAGTRACK_EXPORT DeviceIdentity parse_identity_reply(std::string_view text);
MAGTRACK_EXPORT DeviceSensorMap parse_map_reply(std::string_view text);
MAGTRACK_EXPORT DeviceStatus parse_status_reply(std::string_view text);
MAGTRACK_EXPORT CalibrationStatus parse_cal_reply(std::string_view text);

class MAGTRACK_EXPORT DeviceClient {
 public:
  // Bytes that are not the reply (frames, ASCII data lines, banners, garbage), with their receive time.
  using StreamSink = std::function<void(std::span<const std::uint8_t> bytes, std::uint64_t receive_time_ns)>;
  // Image download progress: bytes received so far of total.
  using Progress = std::function<void(std::size_t done, std::size_t total)>;

  struct Counters {
    std::uint64_t frames_passed = 0;   // segments ending in 0xFF handed to the sink (or dropped)
    std::uint64_t lines_passed = 0;    // non-reply lines
    std::uint64_t garbage_bytes = 0;   // over-long runs with neither terminator
    std::uint64_t stale_replies = 0;   // reply lines drained before a command (late answers)
  };

  explicit DeviceClient(Transport& transport, DeviceClientOptions options = {});

  void set_stream_sink(StreamSink sink) { sink_ = std::move(sink); }

  // Sends `line` and returns the reply text after "ok" (without the leading blank); throws DeviceError
  // on "err ...".
  std::string command(std::string_view line);

  DeviceIdentity identify();
  DeviceSensorMap sensor_map();
  DeviceSensorMap scan();
  unsigned set_rate(unsigned samples_per_second);  // 1..200
  unsigned set_range(unsigned microtesla);         // 200 or 500
  unsigned set_filter(unsigned level);             // 0 (off) .. 3
  unsigned set_oversampling(unsigned ratio);       // 1, 2, 4, 8, 16, 32 (a later `rate` picks again)
  void start();
  void stop();
  void set_binary();
  void set_ascii();
  // Stops streaming first (a one-shot read needs the stream stopped; this also ends a recording).
  OneShotReading read_once();
  DeviceStatus status();
  double temperature_c();
  double supply_volts();
  // Starts a calibration recording into the EEPROM at the current rate; returns its capacity (records).
  unsigned start_recording();
  // The stored recording; nullopt when there is none ("err no recording").
  std::optional<CalibrationStatus> calibration_status();
  // The EEPROM image (header + records) via `image`: "ok image bytes=N" then exactly N raw bytes.
  // Stops streaming first. Throws DeviceError("image: no recording") when there is none.
  std::vector<std::uint8_t> download_image(const Progress& progress = {});

  const Counters& counters() const { return counters_; }
  Transport& transport() { return transport_; }
  // Hands out bytes already received but not yet looked at (what followed the last reply), oldest
  // first; returns how many (0: none). For switching from commands to reading the stream directly.
  std::size_t take_buffered(std::span<std::uint8_t> out, std::uint64_t& receive_time_ns);

 private:
  struct Segment {
    enum class Kind : std::uint8_t { kFrame, kLine, kGarbage } kind = Kind::kFrame;
    std::vector<std::uint8_t> bytes;
    std::uint64_t time_ns = 0;
  };
  void send(std::string_view line);
  void drain();
  // The next segment, or false at the deadline (throws on end of stream or disconnect).
  bool next_segment(Segment& out, std::chrono::steady_clock::time_point deadline, std::string_view waiting_for);
  // Feeds buffered bytes into the segmenter; true when a segment is complete.
  bool cut(Segment& out);
  void pass_on(const Segment& s);
  std::string await_reply(std::string_view command);
  std::size_t read_raw(std::span<std::uint8_t> out, std::chrono::steady_clock::time_point deadline,
                       std::string_view waiting_for);

  Transport& transport_;
  DeviceClientOptions options_;
  StreamSink sink_;
  Counters counters_;
  std::vector<std::uint8_t> in_;  // read buffer
  std::size_t in_pos_ = 0, in_end_ = 0;
  std::uint64_t in_time_ns_ = 0;
  std::vector<std::uint8_t> seg_;  // the segment being assembled
};

// A live device as a frame source: takes a writable transport to a magtrack device, stops whatever it
// was doing, selects binary frames, asks its identity, sensor map and temperature, then starts the
// stream. read() first hands out the bytes that arrived right behind the `ok start` reply, then the
// transport's: the first byte handed out begins a frame (DecoderOptions::aligned_start). The destructor
// sends `stop` (best effort, errors ignored), so the device does not keep streaming.
//
// Commands while streaming: request_temperature() sends `temp`; read() takes reply lines out of the
// stream and hands out everything else unchanged (docs/protocol.md, "Replies stay unambiguous": a frame
// never contains '\r', so a piece ending in "\r\n" that starts with "ok"/"err" is never part of a
// frame). The cut is kept across reads: a piece that may still become a reply line is held back until
// its end shows, which never delays a frame (a frame is complete only at its 0xFF, which releases it).
// No allocation, no lock, one pass over the bytes per read.
class MAGTRACK_EXPORT DeviceStream final : public Transport {
 public:
  explicit DeviceStream(std::unique_ptr<Transport> device, DeviceClientOptions options = {});
  ~DeviceStream() override;
  DeviceStream(const DeviceStream&) = delete;
  DeviceStream& operator=(const DeviceStream&) = delete;

  ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept override;
  void write(std::span<const std::uint8_t> bytes) override { device_->write(bytes); }
  std::string description() const override { return device_->description(); }
  TransportCounters counters() const override { return device_->counters(); }
  bool writable() const override { return true; }

  const std::string& identity() const { return identity_; }  // the `id` reply, e.g. "magtrack-fw 0.1.0 sim k=8"
  const DeviceSensorMap& sensor_map() const { return map_; }
  // The board's temperature asked before `start`, degC; nullopt when the board has none ("err no
  // temperature").
  const std::optional<double>& start_temperature_c() const { return start_temperature_c_; }

  // Temperature readings while streaming (request_temperature() and the replies read() took out).
  struct Readings {
    std::uint64_t requested = 0;    // `temp` commands sent
    std::uint64_t answered = 0;     // "ok temp <t>" replies
    std::uint64_t unavailable = 0;  // "err ..." replies to them (e.g. "err no temperature")
    std::uint64_t unanswered = 0;   // requests given up after reply_timeout (a reply lost or never sent)
    std::uint64_t other_replies = 0;  // reply lines that answered nothing asked here (taken out too)
    double last_c = std::numeric_limits<double>::quiet_NaN();  // the latest answer
    std::uint64_t last_time_ns = 0;                            // when it arrived (steady ns)
  };
  // Sends `temp` unless a request is outstanding (one unanswered for reply_timeout is given up and
  // counted). Returns whether it sent. Throws magtrack::Error when the device cannot be written.
  bool request_temperature();
  const Readings& readings() const noexcept { return readings_; }

 private:
  // Takes reply lines out of buf[0..n) (held bytes first), holds back a possible reply's beginning;
  // returns the bytes left to hand out.
  std::size_t take_out_replies(std::uint8_t* buf, std::size_t n, std::uint64_t time_ns) noexcept;
  void on_reply(const std::uint8_t* line, std::size_t n, std::uint64_t time_ns) noexcept;

  static constexpr std::size_t kMaxHeldReply = 256;  // longer pieces are no reply of interest: passed on

  std::unique_ptr<Transport> device_;
  DeviceClientOptions options_;
  DeviceClient client_;
  std::string identity_;
  DeviceSensorMap map_;
  std::optional<double> start_temperature_c_;
  Readings readings_;
  bool temperature_pending_ = false;
  std::uint64_t temperature_sent_ns_ = 0;
  // The reply cut across reads: bytes held back, whether the piece in progress was already handed out
  // (it is then no reply), whether the last byte seen was '\r'.
  std::array<std::uint8_t, kMaxHeldReply> held_{};
  std::size_t held_n_ = 0;
  std::uint64_t held_time_ns_ = 0;
  bool piece_passed_ = false;
  bool last_was_cr_ = false;
};

}  // namespace magtrack
