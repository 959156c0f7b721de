// DeviceClient: command/reply over a Transport while frames may stream (see device_client.hpp and
// docs/protocol.md for the grammar this parses).
#include "magtrack/device_client.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstring>
#include <span>

#include "magtrack/frame_decoder.hpp"  // steady_now_ns
#include "magtrack/wire.hpp"

namespace magtrack {
namespace {

std::vector<std::string_view> words(std::string_view s) {
  std::vector<std::string_view> out;
  std::size_t i = 0;
  while (i < s.size()) {
    while (i < s.size() && s[i] == ' ') ++i;
    const std::size_t start = i;
    while (i < s.size() && s[i] != ' ') ++i;
    if (i > start) out.push_back(s.substr(start, i - start));
  }
  return out;
}

[[noreturn]] void bad_reply(std::string_view what, std::string_view text) {
  throw Error(fmt::format("unexpected reply to '{}': 'ok {}'", what, text));
}

template <typename T>
bool parse_uint(std::string_view s, T& out) {
  int base = 10;
  if (s.size() > 2 && s[0] == '0' && (s[1] == 'x' || s[1] == 'X')) {
    s = s.substr(2);
    base = 16;
  }
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), out, base);
  return r.ec == std::errc{} && r.ptr == s.data() + s.size();
}

// "key=value" -> value, or empty when the word is not that key.
std::optional<std::string_view> value_of(std::string_view word, std::string_view key) {
  if (word.size() <= key.size() || word.substr(0, key.size()) != key || word[key.size()] != '=') return std::nullopt;
  return word.substr(key.size() + 1);
}

template <typename T>
T keyed(const std::vector<std::string_view>& w, std::string_view key, std::string_view what, std::string_view text) {
  for (std::string_view x : w) {
    if (const auto v = value_of(x, key)) {
      T out{};
      if (!parse_uint(*v, out)) bad_reply(what, text);
      return out;
    }
  }
  bad_reply(what, text);
}

// Like keyed(), for keys that older firmware does not send: absent is nullopt, malformed an error.
template <typename T>
std::optional<T> keyed_if_present(const std::vector<std::string_view>& w, std::string_view key, std::string_view what,
                                  std::string_view text) {
  for (std::string_view x : w)
    if (value_of(x, key)) return keyed<T>(w, key, what, text);
  return std::nullopt;
}

// A line segment's text without its "\r\n" (next_segment's lines always end in one).
std::span<const std::uint8_t> line_text(const std::vector<std::uint8_t>& segment) {
  return std::span<const std::uint8_t>(segment).first(segment.size() >= 2 ? segment.size() - 2 : 0);
}

bool is_reply_line(std::span<const std::uint8_t> line) {
  auto starts = [&](std::string_view p) {
    if (line.size() < p.size() || !std::equal(p.begin(), p.end(), line.begin())) return false;
    return line.size() == p.size() || line[p.size()] == ' ';
  };
  if (!starts("ok") && !starts("err")) return false;
  return std::all_of(line.begin(), line.end(), [](std::uint8_t c) { return c >= 0x20 && c < 0x7F; });
}

// Reply word after "ok" that names the command ("ok rate 200" -> "rate").
unsigned expect_number_reply(std::string_view text, std::string_view word, std::string_view what) {
  const auto w = words(text);
  unsigned v = 0;
  if (w.size() != 2 || w[0] != word || !parse_uint(w[1], v)) bad_reply(what, text);
  return v;
}

void expect_word_reply(std::string_view text, std::string_view word, std::string_view what) {
  const auto w = words(text);
  if (w.size() != 1 || w[0] != word) bad_reply(what, text);
}

double parse_decimal(std::string_view s, std::string_view what, std::string_view text) {
  // "-12.3" / "21.5": from_chars for double is in libstdc++ 11+.
  double v = 0.0;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
  if (r.ec != std::errc{} || r.ptr != s.data() + s.size() || !std::isfinite(v)) bad_reply(what, text);
  return v;
}

}  // namespace

DeviceIdentity parse_identity_reply(std::string_view text) {
  // "magtrack-fw <version> <board> k=<K>"
  const auto w = words(text);
  if (w.size() < 4 || w[0] != "magtrack-fw") bad_reply("id", text);
  DeviceIdentity id;
  id.firmware = std::string(w[0]);
  id.version = std::string(w[1]);
  for (std::size_t i = 2; i + 1 < w.size(); ++i) id.board += (id.board.empty() ? "" : " ") + std::string(w[i]);
  const auto k = value_of(w.back(), "k");
  if (!k || !parse_uint(*k, id.num_sensors)) bad_reply("id", text);
  return id;
}

DeviceSensorMap parse_map_reply(std::string_view text) {
  // "map 0x3D k=5"
  const auto w = words(text);
  DeviceSensorMap m;
  if (w.size() != 3 || w[0] != "map" || !parse_uint(w[1], m.map)) bad_reply("map", text);
  const auto k = value_of(w[2], "k");
  if (!k || !parse_uint(*k, m.num_sensors) || static_cast<std::size_t>(__builtin_popcount(m.map)) != m.num_sensors)
    bad_reply("map", text);
  return m;
}

DeviceStatus parse_status_reply(std::string_view text) {
  // "status frames=.. sensor_failures=.. transport_full=.. clamped=.. last_errors=0x.. rate=.. [recording=0|1]
  //  [overruns=.. worst_task_us=.. data_overruns=..]"
  const auto w = words(text);
  if (w.empty() || w[0] != "status") bad_reply("status", text);
  DeviceStatus s;
  s.frames = keyed<std::uint64_t>(w, "frames", "status", text);
  s.sensor_failures = keyed<std::uint64_t>(w, "sensor_failures", "status", text);
  s.transport_full = keyed<std::uint64_t>(w, "transport_full", "status", text);
  s.clamped = keyed<std::uint64_t>(w, "clamped", "status", text);
  s.last_errors = keyed<std::uint32_t>(w, "last_errors", "status", text);
  s.rate = keyed<unsigned>(w, "rate", "status", text);
  for (std::string_view x : w) {
    if (const auto v = value_of(x, "recording")) {
      if (*v != "0" && *v != "1") bad_reply("status", text);
      s.recording = *v == "1";
    }
  }
  s.overruns = keyed_if_present<std::uint64_t>(w, "overruns", "status", text);
  s.worst_task_us = keyed_if_present<std::uint64_t>(w, "worst_task_us", "status", text);
  s.data_overruns = keyed_if_present<std::uint64_t>(w, "data_overruns", "status", text);
  return s;
}

CalibrationStatus parse_cal_reply(std::string_view text) {
  // "cal n=<count> k=<k> map=0x.. range=<uT> rate=<Sa/s> temp=<0.1 degC or none>"
  const auto w = words(text);
  if (w.empty() || w[0] != "cal") bad_reply("cal", text);
  CalibrationStatus c;
  c.count = keyed<unsigned>(w, "n", "cal", text);
  c.num_sensors = keyed<std::size_t>(w, "k", "cal", text);
  c.map = keyed<std::uint32_t>(w, "map", "cal", text);
  c.range_ut = keyed<unsigned>(w, "range", "cal", text);
  c.rate = keyed<unsigned>(w, "rate", "cal", text);
  if (c.range_ut != 200 && c.range_ut != 500) bad_reply("cal", text);
  bool have_temp = false;
  for (std::string_view x : w) {
    const auto v = value_of(x, "temp");
    if (!v) continue;
    have_temp = true;
    if (*v == "none") break;
    int deci = 0;
    std::string_view digits = *v;
    const bool negative = !digits.empty() && digits[0] == '-';
    if (negative) digits = digits.substr(1);
    if (!parse_uint(digits, deci)) bad_reply("cal", text);
    c.temperature_c = (negative ? -deci : deci) / 10.0;
  }
  if (!have_temp) bad_reply("cal", text);
  return c;
}

DeviceClient::DeviceClient(Transport& transport, DeviceClientOptions options)
    : transport_(transport), options_(options), in_(4096) {
  if (std::string why; !options_.IsValid(&why)) throw Error("DeviceClient: " + why);
  if (!transport_.writable()) throw Error(transport_.description() + ": cannot send commands (read-only)");
}

void DeviceClient::send(std::string_view line) {
  std::string out(line);
  out += "\r\n";
  transport_.write(std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(out.data()), out.size()));
}

void DeviceClient::pass_on(const Segment& s) {
  switch (s.kind) {
    case Segment::Kind::kFrame: ++counters_.frames_passed; break;
    case Segment::Kind::kLine: ++counters_.lines_passed; break;
    case Segment::Kind::kGarbage: counters_.garbage_bytes += s.bytes.size(); break;
  }
  if (sink_) sink_(s.bytes, s.time_ns);
}

bool DeviceClient::cut(Segment& out) {
  while (in_pos_ < in_end_) {
    const std::uint8_t b = in_[in_pos_++];
    seg_.push_back(b);
    const bool frame_end = b == wire::kTerminator;
    const bool line_end = b == '\n' && seg_.size() >= 2 && seg_[seg_.size() - 2] == '\r';
    if (frame_end || line_end || seg_.size() >= options_.max_segment) {
      out.kind = frame_end ? Segment::Kind::kFrame : (line_end ? Segment::Kind::kLine : Segment::Kind::kGarbage);
      out.bytes.swap(seg_);
      seg_.clear();
      out.time_ns = in_time_ns_;
      return true;
    }
  }
  return false;
}

bool DeviceClient::next_segment(Segment& out, std::chrono::steady_clock::time_point deadline,
                                std::string_view waiting_for) {
  for (;;) {
    if (cut(out)) return true;
    // At or past the deadline this still polls once (timeout 0), so drain() sees what has arrived.
    const auto left = std::max(std::chrono::duration_cast<std::chrono::microseconds>(deadline - std::chrono::steady_clock::now()),
                               std::chrono::microseconds(0));
    const ReadResult r = transport_.read(std::span<std::uint8_t>(in_.data(), in_.size()), left);
    in_pos_ = 0;
    in_end_ = r.bytes;
    in_time_ns_ = r.receive_time_ns;
    if (r.bytes > 0) continue;
    if (r.status == ReadStatus::kTimeout && std::chrono::steady_clock::now() >= deadline) return false;
    if (r.status == ReadStatus::kEnd)
      throw Error(fmt::format("{}: the stream ended while waiting for {}", transport_.description(), waiting_for));
    if (r.status == ReadStatus::kDisconnected)
      throw Error(fmt::format("{}: disconnected while waiting for {}", transport_.description(), waiting_for));
  }
}

void DeviceClient::drain() {
  Segment s;
  while (next_segment(s, std::chrono::steady_clock::now(), "queued bytes")) {
    if (s.kind == Segment::Kind::kLine && is_reply_line(line_text(s.bytes))) {
      ++counters_.stale_replies;
      continue;
    }
    pass_on(s);
  }
}

std::string DeviceClient::await_reply(std::string_view command) {
  const auto deadline = std::chrono::steady_clock::now() + options_.reply_timeout;
  const std::string waiting_for = fmt::format("the reply to '{}'", command);
  const std::uint64_t passed_before = counters_.frames_passed + counters_.lines_passed + counters_.garbage_bytes;
  Segment s;
  for (;;) {
    if (!next_segment(s, deadline, waiting_for)) {
      const std::uint64_t other =
          counters_.frames_passed + counters_.lines_passed + counters_.garbage_bytes - passed_before;
      throw Error(fmt::format("{}: no reply to '{}' within {} ms{}", transport_.description(), command,
                              options_.reply_timeout.count(),
                              other == 0 && seg_.empty() ? " (nothing arrived: is it a magtrack device, is DTR set?)"
                                                         : " (only data or unrecognised bytes arrived)"));
    }
    if (s.kind == Segment::Kind::kLine) {
      const std::span<const std::uint8_t> text = line_text(s.bytes);
      if (is_reply_line(text)) {
        std::string line(text.begin(), text.end());
        if (line.rfind("err", 0) == 0) throw DeviceError(std::string(command), line.size() > 4 ? line.substr(4) : "");
        return line.size() > 3 ? line.substr(3) : std::string{};
      }
    }
    pass_on(s);
  }
}

std::string DeviceClient::command(std::string_view line) {
  drain();
  send(line);
  return await_reply(line);
}

DeviceIdentity DeviceClient::identify() { return parse_identity_reply(command("id")); }
DeviceSensorMap DeviceClient::sensor_map() { return parse_map_reply(command("map")); }
DeviceSensorMap DeviceClient::scan() { return parse_map_reply(command("scan")); }

unsigned DeviceClient::set_rate(unsigned samples_per_second) {
  return expect_number_reply(command(fmt::format("rate {}", samples_per_second)), "rate", "rate");
}
unsigned DeviceClient::set_range(unsigned microtesla) {
  return expect_number_reply(command(fmt::format("range {}", microtesla)), "range", "range");
}
unsigned DeviceClient::set_filter(unsigned level) {
  return expect_number_reply(command(fmt::format("filter {}", level)), "filter", "filter");
}
unsigned DeviceClient::set_oversampling(unsigned ratio) {
  return expect_number_reply(command(fmt::format("osr {}", ratio)), "osr", "osr");
}
void DeviceClient::start() { expect_word_reply(command("start"), "start", "start"); }
void DeviceClient::stop() { expect_word_reply(command("stop"), "stop", "stop"); }
void DeviceClient::set_binary() { expect_word_reply(command("binary"), "binary", "binary"); }
void DeviceClient::set_ascii() { expect_word_reply(command("ascii"), "ascii", "ascii"); }
DeviceStatus DeviceClient::status() { return parse_status_reply(command("status")); }

double DeviceClient::temperature_c() {
  const std::string text = command("temp");
  const auto w = words(text);
  if (w.size() != 2 || w[0] != "temp") bad_reply("temp", text);
  return parse_decimal(w[1], "temp", text);
}

double DeviceClient::supply_volts() {
  const std::string text = command("supply");
  const auto w = words(text);
  unsigned mv = 0;
  if (w.size() != 3 || w[0] != "supply" || w[2] != "mV" || !parse_uint(w[1], mv)) bad_reply("supply", text);
  return mv / 1000.0;
}

unsigned DeviceClient::start_recording() {
  const std::string text = command("record");
  const auto w = words(text);
  unsigned capacity = 0;
  if (w.size() != 3 || w[0] != "record" || w[1] != "capacity" || !parse_uint(w[2], capacity)) bad_reply("record", text);
  return capacity;
}

std::optional<CalibrationStatus> DeviceClient::calibration_status() {
  try {
    return parse_cal_reply(command("cal"));
  } catch (const DeviceError& e) {
    if (e.reason() == "no recording") return std::nullopt;
    throw;
  }
}

OneShotReading DeviceClient::read_once() {
  stop();
  drain();
  send("read");
  const auto deadline = std::chrono::steady_clock::now() + options_.reply_timeout;
  Segment s;
  for (;;) {
    if (!next_segment(s, deadline, "the answer to 'read'"))
      throw Error(fmt::format("{}: no answer to 'read' within {} ms", transport_.description(),
                              options_.reply_timeout.count()));
    OneShotReading r;
    r.bytes = s.bytes;
    if (s.kind == Segment::Kind::kFrame) {
      std::int16_t xyz[3 * wire::kMaxSensors] = {};
      std::size_t k = 0;
      const wire::FrameStatus st = wire::parse_frame_body(s.bytes.data(), s.bytes.size() - 1, 0, r.seq, xyz, k);
      if (st != wire::FrameStatus::kOk) {
        pass_on(s);  // e.g. the tail of a frame from before `stop`; the answer follows
        continue;
      }
      r.counts.assign(xyz, xyz + 3 * k);
      return r;
    }
    if (s.kind == Segment::Kind::kLine) {
      const std::span<const std::uint8_t> line = line_text(s.bytes);
      if (is_reply_line(line)) {
        const std::string text(line.begin(), line.end());
        if (text.rfind("err", 0) == 0) throw DeviceError("read", text.size() > 4 ? text.substr(4) : "");
        throw Error(fmt::format("unexpected reply to 'read': '{}'", text));
      }
      // ASCII mode: "seq x0 y0 z0 x1 ...".
      const std::string text(line.begin(), line.end());
      const auto w = words(text);
      bool ok = w.size() >= 4 && (w.size() - 1) % 3 == 0 && parse_uint(w[0], r.seq);
      for (std::size_t i = 1; ok && i < w.size(); ++i) {
        int v = 0;
        const auto res = std::from_chars(w[i].data(), w[i].data() + w[i].size(), v);
        ok = res.ec == std::errc{} && res.ptr == w[i].data() + w[i].size() && v >= -32768 && v <= 32767;
        r.counts.push_back(static_cast<std::int16_t>(v));
      }
      if (ok) {
        r.ascii = true;
        return r;
      }
    }
    pass_on(s);
  }
}

std::size_t DeviceClient::read_raw(std::span<std::uint8_t> out, std::chrono::steady_clock::time_point deadline,
                                   std::string_view waiting_for) {
  if (in_pos_ < in_end_) {
    const std::size_t n = std::min(out.size(), in_end_ - in_pos_);
    std::copy_n(in_.begin() + static_cast<std::ptrdiff_t>(in_pos_), n, out.begin());
    in_pos_ += n;
    return n;
  }
  for (;;) {
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) return 0;
    const ReadResult r =
        transport_.read(out, std::chrono::duration_cast<std::chrono::microseconds>(deadline - now));
    if (r.bytes > 0) return r.bytes;
    if (r.status == ReadStatus::kEnd)
      throw Error(fmt::format("{}: the stream ended during {}", transport_.description(), waiting_for));
    if (r.status == ReadStatus::kDisconnected)
      throw Error(fmt::format("{}: disconnected during {}", transport_.description(), waiting_for));
  }
}

std::vector<std::uint8_t> DeviceClient::download_image(const Progress& progress) {
  stop();
  const std::string text = command("image");
  const auto w = words(text);
  std::size_t total = 0;
  const auto bytes = w.size() == 2 && w[0] == "image" ? value_of(w[1], "bytes") : std::nullopt;
  if (!bytes || !parse_uint(*bytes, total)) bad_reply("image", text);
  if (total > options_.max_image_bytes)
    throw Error(fmt::format("image: the device announces {} bytes, more than the {} accepted", total,
                            options_.max_image_bytes));
  std::vector<std::uint8_t> image(total);
  std::size_t done = 0;
  if (progress) progress(0, total);
  while (done < total) {
    const auto deadline = std::chrono::steady_clock::now() + options_.reply_timeout;
    const std::size_t n = read_raw(std::span<std::uint8_t>(image.data() + done, total - done), deadline,
                                   fmt::format("the image download ({} of {} bytes)", done, total));
    if (n == 0)
      throw Error(fmt::format("{}: image download stalled: {} of {} bytes, nothing for {} ms",
                              transport_.description(), done, total, options_.reply_timeout.count()));
    done += n;
    if (progress) progress(done, total);
  }
  return image;
}

std::size_t DeviceClient::take_buffered(std::span<std::uint8_t> out, std::uint64_t& receive_time_ns) {
  std::size_t n = 0;
  if (!seg_.empty()) {  // a partial segment: it came before what is still in in_
    n = std::min(out.size(), seg_.size());
    std::copy_n(seg_.begin(), n, out.begin());
    seg_.erase(seg_.begin(), seg_.begin() + static_cast<std::ptrdiff_t>(n));
  }
  const std::size_t more = std::min(out.size() - n, in_end_ - in_pos_);
  std::copy_n(in_.begin() + static_cast<std::ptrdiff_t>(in_pos_), more, out.begin() + static_cast<std::ptrdiff_t>(n));
  in_pos_ += more;
  if (n + more > 0) receive_time_ns = in_time_ns_;
  return n + more;
}

DeviceStream::DeviceStream(std::unique_ptr<Transport> device, DeviceClientOptions options)
    : device_(std::move(device)), options_(options), client_(*device_, options) {
  client_.stop();
  client_.set_binary();
  identity_ = client_.command("id");
  (void)parse_identity_reply(identity_);  // a magtrack device, or an error saying what answered
  map_ = client_.sensor_map();
  if (map_.num_sensors == 0) throw Error(device_->description() + ": the device found no sensors (check the cabling, then 'scan')");
  try {
    start_temperature_c_ = client_.temperature_c();
  } catch (const DeviceError&) {
    // "err no temperature": a board without a thermometer; nothing to compare with the calibration.
  }
  client_.start();
}

DeviceStream::~DeviceStream() {
  try {
    client_.stop();
  } catch (const std::exception&) {
    // Unplugged or gone: nothing to stop.
  }
}

bool DeviceStream::request_temperature() {
  const std::uint64_t now = steady_now_ns();
  if (temperature_pending_) {
    const auto waited = std::chrono::nanoseconds(now - temperature_sent_ns_);
    if (waited < options_.reply_timeout) return false;
    ++readings_.unanswered;  // the reply was lost (the device drops a reply it has no room for)
  }
  static constexpr std::uint8_t kTemp[] = {'t', 'e', 'm', 'p', '\r', '\n'};
  device_->write(kTemp);
  temperature_pending_ = true;
  temperature_sent_ns_ = now;
  ++readings_.requested;
  return true;
}

void DeviceStream::on_reply(const std::uint8_t* line, std::size_t n, std::uint64_t time_ns) noexcept {
  const std::string_view text(reinterpret_cast<const char*>(line), n);
  if (temperature_pending_ && text.starts_with("ok temp ")) {
    double v = 0.0;
    const std::string_view number = text.substr(8);
    const auto r = std::from_chars(number.data(), number.data() + number.size(), v);
    if (r.ec == std::errc{} && r.ptr == number.data() + number.size() && std::isfinite(v)) {
      temperature_pending_ = false;
      ++readings_.answered;
      readings_.last_c = v;
      readings_.last_time_ns = time_ns;
      return;
    }
  } else if (temperature_pending_ && text.starts_with("err")) {
    temperature_pending_ = false;
    ++readings_.unavailable;
    return;
  }
  ++readings_.other_replies;
}

std::size_t DeviceStream::take_out_replies(std::uint8_t* buf, std::size_t n, std::uint64_t time_ns) noexcept {
  auto printable = [](std::uint8_t c) { return c >= 0x20 && c < 0x7F; };
  // Whether p[0..len) can still grow into a reply line: "ok" or "err", then a blank or the end, all
  // printable, a '\r' only as the last byte.
  auto may_be_reply = [&](const std::uint8_t* p, std::size_t len) {
    bool ok_form = true, err_form = true;
    for (std::size_t j = 0; j < len; ++j) {
      const std::uint8_t c = p[j];
      if (!printable(c) && !(c == '\r' && j + 1 == len)) return false;
      if (j < 2) ok_form = ok_form && c == "ok"[j];
      if (j == 2) ok_form = ok_form && (c == ' ' || c == '\r');
      if (j < 3) err_form = err_form && c == "err"[j];
      if (j == 3) err_form = err_form && (c == ' ' || c == '\r');
    }
    return ok_form || err_form;
  };
  std::size_t w = 0, piece = 0;  // write position; start of the piece in progress
  auto keep = [&](std::size_t end) {  // hands out buf[piece..end)
    if (w != piece) std::memmove(buf + w, buf + piece, end - piece);
    w += end - piece;
    piece = end;
  };
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint8_t b = buf[i];
    if (b == wire::kTerminator) {
      keep(i + 1);
      piece_passed_ = false;
    } else if (b == '\n' && (i > piece ? buf[i - 1] == '\r' : (i == 0 && last_was_cr_))) {
      // A line. Taken out when it is a reply; handed out otherwise (data lines, banners).
      const std::size_t len = i + 1 - piece;
      if (!piece_passed_ && len >= 4 && may_be_reply(buf + piece, len - 1)) {
        on_reply(buf + piece, len - 2, time_ns);
        piece = i + 1;
      } else {
        keep(i + 1);
      }
      piece_passed_ = false;
    }
  }
  last_was_cr_ = n > 0 && buf[n - 1] == '\r';
  const std::size_t tail = n - piece;
  if (tail > 0 && !piece_passed_ && tail <= held_.size() && may_be_reply(buf + piece, tail)) {
    std::memcpy(held_.data(), buf + piece, tail);
    held_n_ = tail;
    held_time_ns_ = time_ns;
  } else if (tail > 0) {
    keep(n);
    piece_passed_ = true;
  }
  return w;
}

ReadResult DeviceStream::read(std::span<std::uint8_t> out, std::chrono::microseconds timeout) noexcept {
  if (out.size() <= held_.size()) {  // too small to cut in: plain bytes (no command is asked then)
    std::uint64_t t = 0;
    const std::size_t n = client_.take_buffered(out, t);
    if (n > 0) return ReadResult{n, ReadStatus::kData, t};
    return device_->read(out, timeout);
  }
  const std::size_t held = held_n_;
  std::memcpy(out.data(), held_.data(), held);
  held_n_ = 0;
  std::uint64_t t = 0;
  ReadResult r;
  r.bytes = client_.take_buffered(out.subspan(held), t);
  if (r.bytes > 0) {
    r.status = ReadStatus::kData;
    r.receive_time_ns = t;
  } else {
    r = device_->read(out.subspan(held), timeout);
  }
  if (r.bytes == 0) {
    if (held > 0 && (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected)) {
      piece_passed_ = true;  // the end: what was held is no reply after all
      return ReadResult{held, ReadStatus::kData, held_time_ns_};
    }
    std::memcpy(held_.data(), out.data(), held);
    held_n_ = held;
    return r;
  }
  const std::size_t n = take_out_replies(out.data(), held + r.bytes, r.receive_time_ns);
  return ReadResult{n, n > 0 ? ReadStatus::kData : ReadStatus::kTimeout, n > 0 ? r.receive_time_ns : 0};
}

}  // namespace magtrack
