#include "app/console.hpp"

#include "app/ascii_format.hpp"
#include "magtrack/wire.hpp"

#ifndef MAGTRACK_FW_VERSION
#define MAGTRACK_FW_VERSION "0.0.0"
#endif

namespace magtrack::fw::app {
namespace {
constexpr std::size_t kLineMax = 384;  // the longest reply is `status` with a fault (~330 characters)

std::size_t append_hex8(char* out, std::size_t cap, std::size_t pos, unsigned v) {
  constexpr char kDigits[] = "0123456789ABCDEF";
  if (pos + 4 > cap) return cap + 1;
  out[pos++] = '0';
  out[pos++] = 'x';
  out[pos++] = kDigits[(v >> 4) & 0xFu];
  out[pos++] = kDigits[v & 0xFu];
  return pos;
}
}  // namespace

void Console::poll(std::uint32_t now_ms) {
  if (exit_.action != nullptr) {
    if (exit_due()) exit_.action();
    return;  // nothing else is done meanwhile
  }
  if (dumper_.active()) {
    dumper_.step(ctx_.io, step_budget());
    return;  // commands wait until the dump is out (they stay in the receive buffer)
  }
  if (image_.active()) {
    image_.step(ctx_.io, step_budget());
    return;  // likewise for the image
  }
  for (;;) {
    if (rx_pos_ == rx_len_) {
      rx_len_ = ctx_.io.read(rx_, sizeof rx_);
      rx_pos_ = 0;
      if (rx_len_ == 0) return;
    }
    while (rx_pos_ < rx_len_) {
      if (!lines_.feed(rx_[rx_pos_++])) continue;
      if (lines_.overflowed()) {
        reply("err line too long");
        continue;
      }
      const ParseResult r = parse_command(lines_.line(), lines_.length());
      if (r.error == ParseError::kEmpty) continue;
      if (r.error != ParseError::kOk) {
        char line[kLineMax];
        std::size_t pos = append_text(line, sizeof line, 0, "err ");
        pos = append_text(line, sizeof line, pos, to_string(r.error));
        pos = append_text(line, sizeof line, pos, "\r\n");
        send_line(line, pos);
        continue;
      }
      execute(r.command, now_ms);
      // A dump or image now owns the output: the rest of the bytes read wait in rx_ until it is out.
      if (dumper_.active() || image_.active()) return;
    }
  }
}

bool Console::send_line(const char* line, std::size_t n) {
  if (n > kLineMax || ctx_.io.writable() < n) return false;  // no room: the whole reply is dropped
  ctx_.io.write(reinterpret_cast<const std::uint8_t*>(line), n);
  return true;
}

// "<text>[ <number>][<tail>]\r\n"
void Console::reply(const char* text, long number, bool hex, const char* tail) {
  char line[kLineMax];
  std::size_t pos = append_text(line, sizeof line, 0, text);
  if (number >= 0) {
    pos = append_text(line, sizeof line, pos, " ");
    pos = hex ? append_hex8(line, sizeof line, pos, static_cast<unsigned>(number))
              : append_int(line, sizeof line, pos, number);
  }
  if (tail != nullptr) pos = append_text(line, sizeof line, pos, tail);
  pos = append_text(line, sizeof line, pos, "\r\n");
  if (pos <= sizeof line) send_line(line, pos);
}

void Console::execute(const Command& c, std::uint32_t now_ms) {
  ++commands_;
  switch (c.kind) {
    case CommandKind::kRate:
    case CommandKind::kRange:
    case CommandKind::kFilter:
    case CommandKind::kOsr:
      configure(c, now_ms);
      return;
    case CommandKind::kStart:
    case CommandKind::kStop:
    case CommandKind::kRecord:
    case CommandKind::kRead:
    case CommandKind::kBinary:
    case CommandKind::kAscii:
      stream_command(c, now_ms);
      return;
    case CommandKind::kCal:
    case CommandKind::kDump:
    case CommandKind::kImage:
      recording_command(c);
      return;
    case CommandKind::kId:
    case CommandKind::kScan:
    case CommandKind::kMap:
    case CommandKind::kStatus:
    case CommandKind::kTemp:
    case CommandKind::kSupply:
    case CommandKind::kHelp:
      info_command(c);
      return;
    case CommandKind::kFault:
      if (ctx_.inject_fault == nullptr) return reply("err fault: no fault injection on this board");
      return request_exit(ctx_.inject_fault, "ok fault: the board faults on purpose and resets");
    case CommandKind::kDfu:
      if (ctx_.enter_bootloader == nullptr) return reply("err dfu: no bootloader entry on this board");
      stop_streaming(now_ms);  // the reply is the last thing the host reads from this firmware
      return request_exit(ctx_.enter_bootloader, "ok dfu: restarting into the ROM bootloader (USB DFU)");
  }
}

void Console::request_exit(void (*action)(), const char* reply_text) {
  exit_.writable_when_out = ctx_.io.writable();
  reply(reply_text);
  exit_.action = action;
}

// rate, range, filter, osr: the sensors' settings.
void Console::configure(const Command& c, std::uint32_t now_ms) {
  switch (c.kind) {
    case CommandKind::kRate:
      if (ctx_.sampler.running() && refuse_for_link(c.arg, ctx_.sampler.format())) return;
      if (set_rate(c.arg, now_ms)) reply("ok rate", rate_);
      else reply("err rate: sensors", ctx_.sensors.sensor_map(), true, " not all reconfigured");
      return;
    case CommandKind::kRange: {
      if (ctx_.sampler.running()) {  // frames already sent are scaled with the old range
        reply("err running: range would change the scale mid-stream, stop first");
        return;
      }
      // 200 or 500: the parser allows no other.
      const hw::MagnetometerErrors e = ctx_.sensors.set_full_scale_ut(static_cast<std::uint16_t>(c.arg));
      if (e.any()) reply("err range: sensors", e.all(), true, " failed");
      else reply("ok range", c.arg);
      return;
    }
    case CommandKind::kFilter:
    case CommandKind::kOsr: {
      if (ctx_.sensors.sensor_map() == 0) {
        reply("err no sensors");
        return;
      }
      const bool filter = c.kind == CommandKind::kFilter;
      const auto value = static_cast<std::uint8_t>(c.arg);  // the parser allows filter 0..3, osr 1..32
      const hw::MagnetometerErrors e =
          filter ? ctx_.sensors.set_filter_level(value) : ctx_.sensors.set_oversampling(value);
      if (e.any()) reply(filter ? "err filter: sensors" : "err osr: sensors", e.all(), true, " failed");
      else reply(filter ? "ok filter" : "ok osr", c.arg);
      return;
    }
    default:
      return;
  }
}

// start, stop, record, read, bin, ascii: what the sampler sends and where.
void Console::stream_command(const Command& c, std::uint32_t now_ms) {
  switch (c.kind) {
    case CommandKind::kStart:
      if (ctx_.sampler.running()) {
        reply("err running");
        return;
      }
      if (ctx_.sensors.sensor_map() == 0) {
        reply("err no sensors");
        return;
      }
      if (refuse_for_link(rate_, ctx_.sampler.format())) return;
      reply("ok start");
      ctx_.sampler.start();
      ctx_.scheduler.set_enabled(ctx_.sensor_task, true, now_ms);
      return;
    case CommandKind::kStop:
      stop_streaming(now_ms);
      reply("ok stop");
      return;
    case CommandKind::kRecord: {
      const RecordStart r = start_recording(now_ms);
      if (r.error != nullptr) reply(r.error, r.number);
      else reply("ok record capacity", ctx_.recorder->capacity());
      return;
    }
    case CommandKind::kRead:
      if (ctx_.sampler.running()) {
        reply("err running");
        return;
      }
      if (!ctx_.sampler.read_once(ctx_.clock)) reply("err read: sensors", ctx_.sampler.stats().last_errors.all(), true, " failed");
      return;
    case CommandKind::kBinary:
      ctx_.sampler.set_format(OutputFormat::kBinary);
      reply("ok binary");
      return;
    case CommandKind::kAscii:
      if (ctx_.sampler.running() && refuse_for_link(rate_, OutputFormat::kAscii)) return;
      ctx_.sampler.set_format(OutputFormat::kAscii);
      reply("ok ascii");
      return;
    default:
      return;
  }
}

// cal, dump, image: the calibration recording in the EEPROM.
void Console::recording_command(const Command& c) {
  switch (c.kind) {
    case CommandKind::kCal:
      describe_recording();
      return;
    case CommandKind::kDump:
      if (ctx_.sampler.running()) {
        reply("err running");
      } else if (!dumper_.start()) {
        reply("err no recording");
      } else {
        describe_recording();
        dumper_.step(ctx_.io, step_budget());
      }
      return;
    case CommandKind::kImage: {
      if (ctx_.sampler.running()) {
        reply("err running");
        return;
      }
      if (!image_.start()) {
        reply("err image: no recording");
        return;
      }
      char line[kLineMax];
      std::size_t pos = append_text(line, sizeof line, 0, "ok image bytes=");
      pos = append_int(line, sizeof line, pos, static_cast<long>(image_.size()));
      pos = append_text(line, sizeof line, pos, "\r\n");
      if (send_line(line, pos)) image_.step(ctx_.io, step_budget());
      else image_.cancel();  // the line did not fit: send no bytes either
      return;
    }
    default:
      return;
  }
}

// id, map, scan, status, temp, supply, help: what the board is and how it is doing.
void Console::info_command(const Command& c) {
  switch (c.kind) {
    case CommandKind::kId: {
      char line[kLineMax];
      std::size_t pos = append_text(line, sizeof line, 0, "ok magtrack-fw " MAGTRACK_FW_VERSION " ");
      pos = append_text(line, sizeof line, pos, ctx_.board_name);
      pos = append_text(line, sizeof line, pos, " k=");
      pos = append_int(line, sizeof line, pos, static_cast<long>(ctx_.sensors.sensor_count()));
      pos = append_text(line, sizeof line, pos, "\r\n");
      send_line(line, pos);
      return;
    }
    case CommandKind::kScan:
      if (ctx_.sampler.running()) {
        reply("err running");
        return;
      }
      (void)ctx_.sensors.init();  // absent buses are expected; the map says who answered
      [[fallthrough]];
    case CommandKind::kMap: {
      char line[kLineMax];
      std::size_t pos = append_text(line, sizeof line, 0, "ok map ");
      pos = append_hex8(line, sizeof line, pos, ctx_.sensors.sensor_map());
      pos = append_text(line, sizeof line, pos, " k=");
      pos = append_int(line, sizeof line, pos, static_cast<long>(ctx_.sensors.sensor_count()));
      pos = append_text(line, sizeof line, pos, "\r\n");
      send_line(line, pos);
      return;
    }
    case CommandKind::kStatus:
      describe_status();
      return;
    case CommandKind::kTemp: {
      std::int32_t t = 0;
      if (ctx_.thermometer == nullptr || !ctx_.thermometer->read_decicelsius(t)) {
        reply("err no temperature");
        return;
      }
      char line[kLineMax];
      std::size_t pos = append_text(line, sizeof line, 0, t < 0 ? "ok temp -" : "ok temp ");
      const long a = t < 0 ? -static_cast<long>(t) : static_cast<long>(t);
      pos = append_int(line, sizeof line, pos, a / 10);
      pos = append_text(line, sizeof line, pos, ".");
      pos = append_int(line, sizeof line, pos, a % 10);
      pos = append_text(line, sizeof line, pos, "\r\n");
      send_line(line, pos);
      return;
    }
    case CommandKind::kSupply: {
      std::uint32_t mv = 0;
      if (ctx_.supply == nullptr || !ctx_.supply->read_millivolts(mv)) reply("err no supply measurement");
      else reply("ok supply", static_cast<long>(mv), false, " mV");
      return;
    }
    case CommandKind::kHelp:
      reply("ok commands: id map scan rate<1..200> range<200|500> filter<0..3> osr<1..32> start stop read bin ascii status temp supply record cal dump image fault dfu help");
      return;
    default:
      return;
  }
}

bool Console::exit_due() {
  constexpr unsigned kMaxPolls = 100;  // 1 s of console polls
  if (ctx_.io.writable() >= exit_.writable_when_out) ++exit_.polls_drained;
  return exit_.polls_drained >= 2 || ++exit_.polls >= kMaxPolls;
}

std::uint32_t Console::stream_bytes_per_second(std::size_t k, long rate, OutputFormat format) {
  // ASCII: the longest line (5-digit seq, then " -8192" per value).
  const std::size_t per_slot = format == OutputFormat::kBinary ? wire::frame_size(k) : 5 + 6 * 3 * k + 2;
  return static_cast<std::uint32_t>(per_slot * static_cast<std::size_t>(rate));
}

// "err link: <need> B/s for <k> sensors at <rate> Sa/s, over 90 % of the link's <capacity> B/s: lower
// the rate or use USB" when the stream would not fit the output link (the UART; USB is not limited).
bool Console::refuse_for_link(long rate, OutputFormat format) {
  const std::uint32_t capacity = ctx_.io.bytes_per_second();
  const std::uint32_t need = stream_bytes_per_second(ctx_.sensors.sensor_count(), rate, format);
  if (capacity == 0 || 100ull * need <= static_cast<std::uint64_t>(kMaxLinkSharePercent) * capacity) return false;
  char line[kLineMax];
  std::size_t pos = append_text(line, sizeof line, 0, "err link: ");
  pos = append_int(line, sizeof line, pos, static_cast<long>(need));
  pos = append_text(line, sizeof line, pos, " B/s for ");
  pos = append_int(line, sizeof line, pos, static_cast<long>(ctx_.sensors.sensor_count()));
  pos = append_text(line, sizeof line, pos, " sensors at ");
  pos = append_int(line, sizeof line, pos, rate);
  pos = append_text(line, sizeof line, pos, " Sa/s, over 90 % of the link's ");
  pos = append_int(line, sizeof line, pos, static_cast<long>(capacity));
  pos = append_text(line, sizeof line, pos, " B/s: lower the rate or use USB\r\n");
  send_line(line, pos);
  return true;
}

bool Console::set_rate(long rate, std::uint32_t now_ms) {
  rate_ = rate < kMinRate ? kMinRate : (rate > kMaxRate ? kMaxRate : rate);
  ctx_.scheduler.set_period(ctx_.sensor_task, Period::per_second(static_cast<std::uint32_t>(rate_)), now_ms);
  if (ctx_.sensors.sensor_map() == 0) return true;
  // The least noisy over-sampling that still finishes within a sampling period.
  return !ctx_.sensors.set_sample_rate_hz(static_cast<std::uint16_t>(rate_)).any();
}

void Console::stop_streaming(std::uint32_t now_ms) {
  ctx_.scheduler.set_enabled(ctx_.sensor_task, false, now_ms);
  ctx_.sampler.stop();
  if (ctx_.sampler.recording()) {
    (void)ctx_.recorder->finish();  // what was recorded so far stays valid
    ctx_.sampler.set_recorder(nullptr);
  }
}

Console::RecordStart Console::start_recording(std::uint32_t now_ms) {
  if (ctx_.recorder == nullptr) return {"err no eeprom"};
  if (ctx_.sampler.running()) return {"err running"};
  if (ctx_.sensors.sensor_map() == 0) return {"err no sensors"};
  if (rate_ > kMaxRecordRate) return {"err record: at most 50 Sa/s (each record blocks for an EEPROM write), rate is", rate_};
  CalHeader h;
  h.k = static_cast<std::uint8_t>(ctx_.sensors.sensor_count());
  h.sensor_map = ctx_.sensors.sensor_map();
  h.range = cal_range_code(ctx_.sensors.settings().full_scale_ut);
  h.rate = static_cast<std::uint16_t>(rate_);
  std::int32_t t = 0;
  if (ctx_.thermometer != nullptr && ctx_.thermometer->read_decicelsius(t)) h.temperature = static_cast<std::int16_t>(t);
  const hw::EepromStatus s = ctx_.recorder->begin(h);
  if (s != hw::EepromStatus::kOk) return {"err eeprom", static_cast<long>(s)};
  ctx_.sampler.set_recorder(ctx_.recorder);
  ctx_.sampler.start();
  ctx_.scheduler.set_enabled(ctx_.sensor_task, true, now_ms);
  return {};
}

// "ok status frames=.. sensor_failures=.. transport_full=.. clamped=.. last_errors=0x.. rate=..
//  overruns=<skipped task runs> worst_task_us=<longest single task run> data_overruns=<STAT DOR seen>
//  reset=<RCC_CSR cause> fault=<none | kind fault_pc=0x.. fault_lr=.. fault_cfsr=.. fault_hfsr=.. ...>"
void Console::describe_status() {
  const SamplerStats& s = ctx_.sampler.stats();
  char line[kLineMax];
  std::size_t pos = append_text(line, sizeof line, 0, "ok status frames=");
  pos = append_int(line, sizeof line, pos, static_cast<long>(s.frames_sent));
  pos = append_text(line, sizeof line, pos, " sensor_failures=");
  pos = append_int(line, sizeof line, pos, static_cast<long>(s.sensor_failures));
  pos = append_text(line, sizeof line, pos, " transport_full=");
  pos = append_int(line, sizeof line, pos, static_cast<long>(s.transport_full));
  pos = append_text(line, sizeof line, pos, " clamped=");
  pos = append_int(line, sizeof line, pos, static_cast<long>(s.clamped));
  pos = append_text(line, sizeof line, pos, " last_errors=");
  pos = append_hex8(line, sizeof line, pos, s.last_errors.all());
  pos = append_text(line, sizeof line, pos, " rate=");
  pos = append_int(line, sizeof line, pos, rate_);
  // Whether a calibration recording is running: a host waits on it (`magtrack-cli acquire --wait`).
  pos = append_text(line, sizeof line, pos, ctx_.sampler.recording() ? " recording=1" : " recording=0");
  pos = append_text(line, sizeof line, pos, " overruns=");
  pos = append_int(line, sizeof line, pos, static_cast<long>(ctx_.scheduler.total_skipped()));
  pos = append_text(line, sizeof line, pos, " worst_task_us=");
  pos = append_int(line, sizeof line, pos, static_cast<long>(ctx_.scheduler.worst_us()));
  pos = append_text(line, sizeof line, pos, " data_overruns=");
  pos = append_int(line, sizeof line, pos, static_cast<long>(ctx_.sensors.data_overruns()));
  pos = append_text(line, sizeof line, pos, " reset=");
  pos = append_text(line, sizeof line, pos, ctx_.reset_cause != nullptr ? ctx_.reset_cause : "unknown");
  pos = append_text(line, sizeof line, pos, " fault=");
  if (ctx_.last_fault == nullptr || !valid(*ctx_.last_fault)) {
    pos = append_text(line, sizeof line, pos, "none");
  } else if (pos < sizeof line) {
    const std::size_t n = describe(*ctx_.last_fault, line + pos, sizeof line - pos);
    pos = n == 0 ? sizeof line + 1 : pos + n;
  }
  pos = append_text(line, sizeof line, pos, "\r\n");
  send_line(line, pos);
}

// "ok cal n=<count> k=<k> map=0x.. range=<uT> rate=<Sa/s> temp=<0.1 degC or none>"
void Console::describe_recording() {
  CalHeader h;
  if (ctx_.recorder == nullptr || !ctx_.recorder->load(h)) {
    reply("err no recording");
    return;
  }
  char line[kLineMax];
  std::size_t pos = append_text(line, sizeof line, 0, "ok cal n=");
  pos = append_int(line, sizeof line, pos, h.count);
  pos = append_text(line, sizeof line, pos, " k=");
  pos = append_int(line, sizeof line, pos, h.k);
  pos = append_text(line, sizeof line, pos, " map=");
  pos = append_hex8(line, sizeof line, pos, h.sensor_map);
  pos = append_text(line, sizeof line, pos, h.range == 1 ? " range=200" : " range=500");
  pos = append_text(line, sizeof line, pos, " rate=");
  pos = append_int(line, sizeof line, pos, h.rate);
  pos = append_text(line, sizeof line, pos, " temp=");
  if (h.temperature == INT16_MIN) pos = append_text(line, sizeof line, pos, "none");
  else pos = append_int(line, sizeof line, pos, h.temperature);
  pos = append_text(line, sizeof line, pos, "\r\n");
  send_line(line, pos);
}

}  // namespace magtrack::fw::app
