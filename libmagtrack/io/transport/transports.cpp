// Transport specs: parsing, the open_transport() dispatcher and list_devices() (docs/devices.md).
#include "magtrack/transports.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <filesystem>
#include <fstream>

#include "magtrack/error.hpp"
#include "usb_devices.hpp"

namespace magtrack {
namespace {

bool starts_with(std::string_view s, std::string_view p) { return s.substr(0, p.size()) == p; }

bool parse_hex16(std::string_view s, std::uint16_t& out) {
  if (s.empty() || s.size() > 4) return false;
  unsigned v = 0;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), v, 16);
  if (r.ec != std::errc{} || r.ptr != s.data() + s.size()) return false;
  out = static_cast<std::uint16_t>(v);
  return true;
}

[[noreturn]] void bad_spec(std::string_view spec, const std::string& why) {
  throw Error(fmt::format("transport spec '{}': {}; accepted forms:\n{}", spec, why, transport_spec_help()));
}

// Splits a command line on blanks; '...' and "..." group (no escapes inside '...', \" and \\ inside "...").
std::vector<std::string> split_words(std::string_view spec, std::string_view text) {
  std::vector<std::string> words;
  std::string word;
  bool in_word = false;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (c == ' ' || c == '\t') {
      if (in_word) words.push_back(std::move(word));
      word.clear();
      in_word = false;
      continue;
    }
    in_word = true;
    if (c == '\'' || c == '"') {
      const char quote = c;
      bool closed = false;
      for (++i; i < text.size(); ++i) {
        if (text[i] == quote) {
          closed = true;
          break;
        }
        if (quote == '"' && text[i] == '\\' && i + 1 < text.size() && (text[i + 1] == '"' || text[i + 1] == '\\')) ++i;
        word += text[i];
      }
      if (!closed) bad_spec(spec, "unterminated quote");
      continue;
    }
    word += c;
  }
  if (in_word) words.push_back(std::move(word));
  return words;
}

std::string read_line_file(const std::filesystem::path& p) {
  std::ifstream f(p);
  std::string s;
  std::getline(f, s);
  return s;
}

}  // namespace

bool UsbOptions::IsValid(std::string* error) const {
  auto bad = [&](const char* why) {
    if (error != nullptr) *error = why;
    return false;
  };
  if (transfers < 1 || transfers > 64) return bad("usb: transfers must be 1..64");
  if (transfer_bytes < 64 || transfer_bytes % 64 != 0 || transfer_bytes > (1u << 20))
    return bad("usb: transfer_bytes must be a multiple of 64 up to 1 MiB");
  if (ring_slots < 2) return bad("usb: ring_slots must be >= 2");
  if (reconnect_poll.count() <= 0 || write_timeout.count() <= 0) return bad("usb: reconnect_poll and write_timeout must be > 0");
  return true;
}

bool TransportOptions::IsValid(std::string* error) const {
  if (!usb.IsValid(error)) return false;
  if (baud == 0 || connect_timeout.count() <= 0 || write_timeout.count() <= 0) {
    if (error != nullptr) *error = "baud, connect_timeout and write_timeout must be > 0";
    return false;
  }
  return true;
}

std::string transport_spec_help() {
  return "  usb                     the one magtrack USB device (1209:4d54)\n"
         "  usb:SERIAL              the magtrack USB device with this serial number\n"
         "  usb:VID:PID[:SERIAL]    a USB CDC-ACM device with this VID:PID (hex)\n"
         "  tty:/dev/ttyACM0        a serial port (a bare /dev/... path also works)\n"
         "  tcp:HOST:PORT           a TCP byte stream (QEMU -serial tcp:..., ser2net)\n"
         "  exec:PROGRAM ARGS...    a program's stdin/stdout\n"
         "  sim[:ARGS...]           magtrack-fw-sim, the firmware on a simulated board\n"
         "  file:PATH               raw bytes from a file\n"
         "  -                       raw bytes from stdin\n"
         "  rec:PATH                a magtrack recording (replay)\n";
}

TransportSpec parse_transport_spec(std::string_view spec) {
  TransportSpec s;
  if (spec.empty()) bad_spec(spec, "empty");
  if (spec == "-") {
    s.kind = TransportSpec::Kind::kStdin;
    return s;
  }
  if (starts_with(spec, "/dev/")) {
    s.kind = TransportSpec::Kind::kTty;
    s.path = std::string(spec);
    return s;
  }
  const std::size_t colon = spec.find(':');
  const std::string_view scheme = spec.substr(0, colon);
  const std::string_view rest = colon == std::string_view::npos ? std::string_view{} : spec.substr(colon + 1);
  const bool has_rest = colon != std::string_view::npos;
  if (scheme == "usb") {
    s.kind = TransportSpec::Kind::kUsb;
    if (!has_rest) return s;
    std::vector<std::string_view> parts;
    for (std::size_t start = 0;;) {
      const std::size_t c = rest.find(':', start);
      parts.push_back(rest.substr(start, c == std::string_view::npos ? std::string_view::npos : c - start));
      if (c == std::string_view::npos) break;
      start = c + 1;
    }
    if (parts.size() == 1) {
      if (parts[0].empty()) bad_spec(spec, "empty serial number");
      s.serial = std::string(parts[0]);
      return s;
    }
    if (parts.size() > 3 || !parse_hex16(parts[0], s.vid) || !parse_hex16(parts[1], s.pid))
      bad_spec(spec, "usb:VID:PID[:SERIAL] wants VID and PID as 1-4 hex digits");
    if (parts.size() == 3) {
      if (parts[2].empty()) bad_spec(spec, "empty serial number");
      s.serial = std::string(parts[2]);
    }
    return s;
  }
  if (scheme == "tty") {
    s.kind = TransportSpec::Kind::kTty;
    if (rest.empty()) bad_spec(spec, "tty: needs a device path");
    s.path = std::string(rest);
    return s;
  }
  if (scheme == "tcp") {
    s.kind = TransportSpec::Kind::kTcp;
    const std::size_t last = rest.rfind(':');
    if (last == std::string_view::npos || last == 0) bad_spec(spec, "tcp: wants HOST:PORT");
    std::string_view host = rest.substr(0, last);
    if (host.size() >= 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
    const std::string_view port = rest.substr(last + 1);
    unsigned p = 0;
    const auto r = std::from_chars(port.data(), port.data() + port.size(), p);
    if (port.empty() || r.ec != std::errc{} || r.ptr != port.data() + port.size() || p == 0 || p > 65535)
      bad_spec(spec, "tcp: the port must be 1..65535");
    if (host.empty()) bad_spec(spec, "tcp: empty host");
    s.host = std::string(host);
    s.port = static_cast<std::uint16_t>(p);
    return s;
  }
  if (scheme == "exec") {
    s.kind = TransportSpec::Kind::kExec;
    s.args = split_words(spec, rest);
    if (s.args.empty()) bad_spec(spec, "exec: needs a program");
    return s;
  }
  if (scheme == "sim") {
    s.kind = TransportSpec::Kind::kSim;
    s.args = split_words(spec, rest);
    return s;
  }
  if (scheme == "file" || scheme == "rec") {
    s.kind = scheme == "file" ? TransportSpec::Kind::kFile : TransportSpec::Kind::kRecording;
    if (rest.empty()) bad_spec(spec, std::string(scheme) + ": needs a path");
    s.path = std::string(rest);
    return s;
  }
  bad_spec(spec, "unknown kind");
}

std::unique_ptr<Transport> open_transport(std::string_view spec, const TransportOptions& options) {
  return open_transport(parse_transport_spec(spec), options);
}

std::unique_ptr<Transport> open_transport(const TransportSpec& spec, const TransportOptions& options) {
  if (std::string why; !options.IsValid(&why)) throw Error("open_transport: " + why);
  switch (spec.kind) {
    case TransportSpec::Kind::kUsb: return open_usb(spec.vid, spec.pid, spec.serial, options.usb);
    case TransportSpec::Kind::kTty: return open_tty(spec.path, options.baud, options.write_timeout);
    case TransportSpec::Kind::kTcp:
      return open_tcp(spec.host, spec.port, options.connect_timeout, options.write_timeout);
    case TransportSpec::Kind::kExec: return open_process(spec.args, options.write_timeout);
    case TransportSpec::Kind::kSim: {
      std::vector<std::string> argv{find_fw_sim(options.sim_program)};
      argv.insert(argv.end(), spec.args.begin(), spec.args.end());
      return open_process(argv, options.write_timeout);
    }
    case TransportSpec::Kind::kFile: return open_file_transport("file:" + spec.path, options.file);
    case TransportSpec::Kind::kStdin: return open_file_transport("-", options.file);
    case TransportSpec::Kind::kRecording: return open_file_transport("rec:" + spec.path, options.file);
  }
  throw Error("open_transport: unknown transport kind");
}

DeviceList list_devices(std::uint16_t vid, std::uint16_t pid) {
  DeviceList out;
  detail::list_usb_devices(vid, pid, out);
  std::vector<std::string> ttys;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("/dev", ec)) {
    const std::string name = entry.path().filename().string();
    if (starts_with(name, "ttyACM")) ttys.push_back(name);
  }
  std::sort(ttys.begin(), ttys.end());
  for (const std::string& name : ttys) {
    DeviceEntry e;
    e.kind = DeviceEntry::Kind::kTty;
    e.spec = "tty:/dev/" + name;
    // /sys/class/tty/ttyACMn/device is the USB interface; its parent the USB device.
    const std::filesystem::path usb_dev = std::filesystem::path("/sys/class/tty") / name / "device" / "..";
    std::uint16_t v = 0, p = 0;
    if (parse_hex16(read_line_file(usb_dev / "idVendor"), v) && parse_hex16(read_line_file(usb_dev / "idProduct"), p)) {
      e.vid = v;
      e.pid = p;
      e.serial = read_line_file(usb_dev / "serial");
      e.product = read_line_file(usb_dev / "product");
    }
    out.devices.push_back(std::move(e));
  }
  return out;
}

}  // namespace magtrack
