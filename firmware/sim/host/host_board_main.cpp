// magtrack-fw-sim: the firmware application on the simulated board as a program, a stand-in device for
// host tools and demos. Commands on stdin, replies and frames on stdout; `--help` lists the options
// (firmware/README.md and docs/devices.md describe them).
//
// Time: the board's millisecond clock runs `--speed` times the wall clock, stepped one millisecond at a
// time so every task, conversion and EEPROM poll sees the same board time as at speed 1. When the host
// cannot keep up the board runs slower than asked (never skipping board time), so a slow machine or a
// sanitizer build changes how long a run takes, not what the board does.
#include <fcntl.h>
#include <poll.h>
#include <sys/stat.h>
#include <unistd.h>

#include <CLI/CLI.hpp>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <functional>
#include <iterator>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "sim/host/host_board.hpp"
#include "sim/host/link_faults.hpp"
#include "sim/host/pty_listener.hpp"
#include "sim/host/tcp_listener.hpp"
#include "util/ring_buffer.hpp"

#ifdef MAGTRACK_FW_SIM_WITH_LIBRARY
#include "sim/host/library_feed.hpp"
#include "sim/host/recording_start_feed.hpp"
#endif

namespace {

using namespace magtrack::fw;

struct Options {
  unsigned long mask = 0xFF;
  double seconds = 0;  // board seconds; 0: until stdin closes
  std::string scene = "rotating";
  std::uint64_t seed = 1;
  std::string eeprom_file;
  std::optional<double> temperature_c;
  double ramp_c_per_s = 0.0;
  std::optional<double> field_ut;
  double speed = 1.0;
  std::string listen;  // tcp:HOST:PORT, pty, or empty: stdin/stdout
  bool hold_p0 = false;
  sim::FaultPlan faults;  // --fault: what the link does to the board's output
};

[[noreturn]] void fail(const std::string& why) {
  std::fprintf(stderr, "magtrack-fw-sim: error: %s\n", why.c_str());
  std::exit(2);
}

// A finite number in [lo, hi]: CLI11's Range lets NaN through (every comparison with it is false).
CLI::Validator finite_in(double lo, double hi) {
  return CLI::Validator(
      [lo, hi](std::string& s) -> std::string {
        char* end = nullptr;
        const double v = std::strtod(s.c_str(), &end);
        if (end == s.c_str() || *end != '\0') return "'" + s + "' is not a number";
        if (!std::isfinite(v) || v < lo || v > hi)
          return "'" + s + "' is outside " + CLI::detail::to_string(lo) + ".." + CLI::detail::to_string(hi);
        return std::string();
      },
      "FLOAT in [" + CLI::detail::to_string(lo) + ", " + CLI::detail::to_string(hi) + "]");
}

Options parse_options(int argc, char** argv) {
  Options o;
  CLI::App app{"magtrack-fw-sim: the magtrack firmware application on a simulated board (firmware/README.md)",
               "magtrack-fw-sim"};
  app.add_option("--sensors", o.mask, "Buses with a sensor, a mask 0x01..0xFF (scene rotating)")
      ->check(CLI::Range(1ul, 0xFFul))
      ->capture_default_str();
  app.add_option("--seconds", o.seconds, "Stop after this many seconds of board time (0: when stdin closes)")
      ->check(finite_in(0.0, 1e9))
      ->capture_default_str();
  std::vector<std::string> scenes = {"rotating"};
#ifdef MAGTRACK_FW_SIM_WITH_LIBRARY
  scenes.insert(scenes.end(), {"paper-circle", "tumble"});
#endif
  app.add_option("--scene", o.scene,
                 "What the sensors see: rotating (a 5 uT field turning over a fixed background), paper-circle "
                 "(the paper's 3 + 5 array, the magnet on its Fig. 5 circle), tumble (the same array turned "
                 "smoothly through random attitudes in a homogeneous field: a calibration recording)")
      ->check(CLI::IsMember(scenes))
      ->capture_default_str();
  app.add_option("--seed", o.seed, "Seed of the sensor errors (the same in every scene), the noise and the tumble")
      ->check(CLI::Validator(
          [](std::string& s) {  // CLI11 would wrap "-1" around to 2^64 - 1
            return !s.empty() && s[0] != '-' && s[0] != '+' ? std::string() : "'" + s + "' is no seed (0..2^64-1)";
          },
          "0..2^64-1"))
      ->capture_default_str();
  app.add_option("--field-uT", o.field_ut, "Scene tumble: the homogeneous field's modulus, uT (default 46.5)")
      ->check(finite_in(1.0, 400.0));
  app.add_option("--speed", o.speed, "Run the board this many times faster than real time (its clock, the "
                                     "sampler and the EEPROM timing alike)")
      ->check(finite_in(0.01, 1000.0))
      ->capture_default_str();
  app.add_option("--eeprom", o.eeprom_file, "Keep the simulated EEPROM in FILE: loaded at start if it exists, "
                                            "saved at exit (a recording outlives the process)");
  app.add_option("--listen", o.listen, "Serve the board on tcp:HOST:PORT (port 0: any free one, printed on "
                                      "stderr), or on a pseudo-terminal with 'pty' (its path printed on stderr: "
                                      "tty:/dev/pts/N), instead of stdin/stdout, one host at a time; it keeps "
                                      "running, and keeps its state, between connections until SIGTERM or SIGINT");
  app.add_flag("--hold-p0", o.hold_p0, "Button P0 held at power-up, on battery (no USB power): the board records "
                                       "a calibration at Cal_rate by itself, flashes its LED, and 30 s after "
                                       "the recording ends switches itself off; the program then exits 0");
  app.add_option("--temperature", o.temperature_c, "Give the board a thermometer reading DEGC at start")
      ->check(finite_in(-40.0, 125.0));
  app.add_option("--temperature-ramp", o.ramp_c_per_s, "Thermometer change per second of board time, DEGC/s")
      ->check(finite_in(-100.0, 100.0))
      ->capture_default_str();
  std::vector<std::string> fault_specs;
  app.add_option("--fault", fault_specs,
                 "A faulty link (repeatable), on the stream the board sends after its 'ok start' reply, times "
                 "in board seconds from that reply, seeded by --seed: drop:RATE (each byte lost with probability RATE), garbage:RATE (a "
                 "random byte inserted), stall:AT_S:FOR_S (nothing sent for FOR_S, those frames lost), "
                 "disconnect:AT_S (the link closes: the program ends, or --listen drops the host). The link's "
                 "counts are printed on stderr at the end")
      ->type_name("FAULT");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    std::exit(rc == 0 ? 0 : 2);  // --help: 0; any usage error: 2, as the tools
  }
  if (o.field_ut && o.scene != "tumble") fail("--field-uT applies to --scene tumble only");
  o.faults.seed = o.seed;
  for (const std::string& f : fault_specs)
    if (std::string why; !sim::add_fault(f, o.faults, why)) fail("--fault " + why);
  if (!o.listen.empty() && o.listen != "pty") {
    std::string host, error;
    std::uint16_t port = 0;
    if (!sim::parse_listen_spec(o.listen, host, port, error)) fail("--listen " + error);
  }
  return o;
}

// Loads the EEPROM image; a missing file is an erased chip (left empty), a file of another size an error.
// The size is checked before reading, and only a regular file is read (/dev/zero or a FIFO would not end):
// looked at before it is opened (opening some devices has effects), and the opened file checked again, so
// a file swapped in between is caught too.
void load_eeprom(const std::string& path, std::vector<std::uint8_t>& mem) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) return;
  auto check = [&path](const struct stat& s) {
    if (!S_ISREG(s.st_mode)) fail("--eeprom " + path + ": not a regular file (give the file the EEPROM is kept in)");
    if (static_cast<std::uint64_t>(s.st_size) != sim::SimEeprom::kSize)
      fail("--eeprom " + path + ": " + std::to_string(s.st_size) + " bytes, expected " +
           std::to_string(sim::SimEeprom::kSize) + " (a 24M01 image)");
  };
  check(st);
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY);
  if (fd < 0) fail("--eeprom " + path + ": cannot open it: " + std::strerror(errno));
  if (::fstat(fd, &st) != 0) fail("--eeprom " + path + ": cannot read it: " + std::strerror(errno));
  check(st);
  std::vector<std::uint8_t> bytes(sim::SimEeprom::kSize);
  for (std::size_t done = 0; done < bytes.size();) {
    const ssize_t n = ::read(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) fail("--eeprom " + path + ": cannot read it" + (n < 0 ? std::string(": ") + std::strerror(errno) : std::string(" (shorter than it was)")));
    done += static_cast<std::size_t>(n);
  }
  ::close(fd);
  mem = std::move(bytes);
}

// Written to a new temporary beside it (mkstemp: O_EXCL, never through a planted link), then renamed.
void save_eeprom(const std::string& path, const std::vector<std::uint8_t>& mem) {
  std::string tmpl = path + ".XXXXXX";
  const int fd = ::mkstemp(tmpl.data());
  bool ok = fd >= 0;
  for (std::size_t done = 0; ok && done < mem.size();) {
    const ssize_t n = ::write(fd, mem.data() + done, mem.size() - done);
    if (n < 0 && errno == EINTR) continue;
    ok = n > 0;
    if (ok) done += static_cast<std::size_t>(n);
  }
  if (fd >= 0) ok = ::close(fd) == 0 && ok;
  ok = ok && std::rename(tmpl.c_str(), path.c_str()) == 0;
  if (!ok) {
    const int err = errno;
    if (fd >= 0) ::unlink(tmpl.c_str());
    std::fprintf(stderr, "magtrack-fw-sim: cannot save the EEPROM to %s: %s\n", path.c_str(), std::strerror(err));
  }
}

// The feed for --scene; library scenes also decide which buses carry a sensor.
struct SceneFeed {
  std::unique_ptr<sim::SensorFeed> feed;
  std::function<void(const app::Sampler&)> watch_recordings;  // set for a feed that restarts with them
};

SceneFeed make_feed(const Options& o, unsigned long& mask) {
  if (o.scene == "rotating") return {std::make_unique<sim::RotatingFieldFeed>(), nullptr};
#ifdef MAGTRACK_FW_SIM_WITH_LIBRARY
  if (o.scene == "tumble") {  // the board is turned from its recording's start: a reproducible recording
    auto tumble = std::make_unique<sim::RecordingStartFeed<sim::LibraryFeed>>(
        sim::LibraryFeed::tumble(o.seed, o.field_ut.value_or(46.5)));
    mask = tumble->feed().buses();
    auto* watcher = tumble.get();
    return {std::move(tumble), [watcher](const app::Sampler& s) { watcher->watch(s); }};
  }
  auto library = std::make_unique<sim::LibraryFeed>(sim::LibraryFeed::paper_circle(o.seed));
  mask = library->buses();
  return {std::move(library), nullptr};
#else
  (void)mask;
  fail("--scene " + o.scene + " needs libmagtrack (build inside the magtrack tree)");
#endif
}

using HostIo = sim::TcpListener::Io;

// The board's wall-clock pacing: board time = speed x wall time, but never more than kMaxStepMs of
// board time per call, so a host that falls behind slows the board down instead of skipping time.
class BoardClock {
 public:
  explicit BoardClock(double speed) : speed_(speed), last_(std::chrono::steady_clock::now()) {}
  // Board milliseconds to run now.
  std::uint32_t due_ms() {
    const auto now = std::chrono::steady_clock::now();
    debt_ms_ += std::chrono::duration<double, std::milli>(now - last_).count() * speed_;
    last_ = now;
    if (debt_ms_ > kMaxStepMs) debt_ms_ = kMaxStepMs;
    const auto whole = static_cast<std::uint32_t>(debt_ms_);
    debt_ms_ -= whole;
    return whole;
  }

 private:
  static constexpr double kMaxStepMs = 200.0;
  double speed_;
  std::chrono::steady_clock::time_point last_;
  double debt_ms_ = 0.0;
};

volatile std::sig_atomic_t g_stop = 0;
extern "C" void on_signal(int) { g_stop = 1; }

// The stdin/stdout link. Its input closes at end of file; pump_out() fails once stdout's reader is gone.
class StdioLink {
 public:
  StdioLink(HostIo& io, sim::LinkFaults* faults) : io_(io), faults_(faults) {}
  bool input_open() const { return input_open_; }
  // Waits up to timeout_ms for input, then moves what arrived into the board.
  void pump_in(int timeout_ms) {
    if (!input_open_) {
      if (timeout_ms > 0) ::poll(nullptr, 0, timeout_ms);
      return;
    }
    pollfd p{STDIN_FILENO, POLLIN, 0};
    if (::poll(&p, 1, timeout_ms) > 0) {
      std::uint8_t in[256];
      const ssize_t n = ::read(STDIN_FILENO, in, sizeof in);
      if (n > 0) backlog_.insert(backlog_.end(), in, in + n);
      else if (n == 0 || (p.revents & (POLLHUP | POLLERR)) != 0) input_open_ = false;
    }
    feed_backlog();
  }
  // Whatever the board sent (at board time now_ms) goes to stdout, through the faults if any; false when
  // the reader went away or the link disconnected.
  bool pump_out(std::uint64_t now_ms) {
    feed_backlog();
    std::uint8_t board[1024];
    bool wrote = false;
    for (std::size_t n; (n = io_.host_receive(board, sizeof board)) != 0;) {
      const std::uint8_t* out = board;
      if (faults_ != nullptr) {
        faulty_.clear();
        faults_->apply(board, n, now_ms, faulty_);
        out = faulty_.data();
        n = faulty_.size();
      }
      if (n > 0 && std::fwrite(out, 1, n, stdout) != n) return false;
      wrote = wrote || n > 0;
    }
    if (wrote && std::fflush(stdout) != 0) return false;
    return faults_ == nullptr || !faults_->disconnected();
  }

 private:
  // The board's receive ring is small: keep what does not fit yet instead of dropping it.
  void feed_backlog() {
    if (backlog_.empty()) return;
    const std::size_t n = io_.host_send(backlog_.data(), backlog_.size());
    backlog_.erase(backlog_.begin(), backlog_.begin() + static_cast<std::ptrdiff_t>(n));
  }
  HostIo& io_;
  sim::LinkFaults* faults_;
  std::vector<std::uint8_t> backlog_, faulty_;
  bool input_open_ = true;
};

// Runs the board on `link` until the run is over: --seconds of board time, stdin closed (stdin link,
// without --hold-p0), the reader gone, a signal, or the board switching itself off.
template <typename Link>
void run_board(const Options& o, sim::HostBoard& host, Link& link) {
  BoardClock clock(o.speed);
  const auto end_ms = static_cast<std::uint64_t>(std::llround(o.seconds * 1000.0));
  std::uint64_t board_ms = 0;
  while (g_stop == 0) {
    if (end_ms > 0 && board_ms >= end_ms) return;
    if (end_ms == 0 && !o.hold_p0 && !link.input_open()) return;
    if (host.powered_off()) {
      std::fprintf(stderr, "magtrack-fw-sim: the board switched itself off (battery, no USB power) after %.1f s\n",
                   static_cast<double>(board_ms) / 1000.0);
      return;
    }
    link.pump_in(1);
    for (std::uint32_t n = clock.due_ms(); n > 0 && !host.powered_off(); --n) {
      host.step(static_cast<std::uint32_t>(++board_ms));
      if (!link.pump_out(board_ms)) return;
      if (end_ms > 0 && board_ms >= end_ms) break;
    }
  }
}

// A TcpListener or PtyListener as a run_board link: the input never "closes" (hosts come and go).
template <typename Listener>
class ListenLink {
 public:
  explicit ListenLink(Listener& l) : listener_(l) {}
  bool input_open() const { return true; }
  void pump_in(int timeout_ms) { listener_.pump_in(timeout_ms); }
  bool pump_out(std::uint64_t now_ms) {
    listener_.pump_out(now_ms);
    return true;
  }

 private:
  Listener& listener_;
};

// --listen tcp:HOST:PORT; false when the address cannot be bound (said on stderr).
bool serve_tcp(const Options& o, sim::HostBoard& host, HostIo& io, sim::LinkFaults* faults) {
  std::string host_name, error;
  std::uint16_t port = 0;
  (void)sim::parse_listen_spec(o.listen, host_name, port, error);
  std::unique_ptr<sim::TcpListener> listener;
  try {
    listener = std::make_unique<sim::TcpListener>(host_name, port, io);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "magtrack-fw-sim: error: %s\n", e.what());
    return false;
  }
  listener->set_faults(faults);
  std::fprintf(stderr, "magtrack-fw-sim: listening on tcp:%s:%u\n", host_name.c_str(), listener->port());
  ListenLink<sim::TcpListener> link(*listener);
  run_board(o, host, link);
  return true;
}

// --listen pty; false when no pseudo-terminal can be made (said on stderr).
bool serve_pty(const Options& o, sim::HostBoard& host, HostIo& io, sim::LinkFaults* faults) {
  std::unique_ptr<sim::PtyListener> listener;
  try {
    listener = std::make_unique<sim::PtyListener>(io);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "magtrack-fw-sim: error: %s\n", e.what());
    return false;
  }
  listener->set_faults(faults);
  std::fprintf(stderr, "magtrack-fw-sim: listening on tty:%s\n", listener->path().c_str());
  ListenLink<sim::PtyListener> link(*listener);
  run_board(o, host, link);
  return true;
}

int run(const Options& o, unsigned long mask, const SceneFeed& scene) {
  auto io = std::make_unique<HostIo>();
  sim::HostBoardOptions bo;
  bo.hold_p0 = o.hold_p0;
  bo.usb_power = !o.hold_p0;  // --hold-p0 is the battery-mode calibration
  if (o.temperature_c) {
    bo.thermometer = true;
    bo.temperature_c = *o.temperature_c;
    bo.temperature_ramp_c_per_s = o.ramp_c_per_s;
  }
  // The EEPROM's contents are there before the board powers up (a boot-time recording replaces them).
  if (!o.eeprom_file.empty()) load_eeprom(o.eeprom_file, bo.eeprom_image);
  sim::HostBoard host(*io, static_cast<hw::BusMask>(mask), *scene.feed, bo);
  if (scene.watch_recordings) scene.watch_recordings(host.sampler());
  std::optional<sim::LinkFaults> faults;
  if (o.faults.any()) faults.emplace(o.faults);
  sim::LinkFaults* const link_faults = faults ? &*faults : nullptr;
  if (o.listen.empty()) {
    StdioLink link(*io, link_faults);
    run_board(o, host, link);
  } else if (!(o.listen == "pty" ? serve_pty(o, host, *io, link_faults) : serve_tcp(o, host, *io, link_faults))) {
    return 1;
  }
  if (!o.eeprom_file.empty()) save_eeprom(o.eeprom_file, host.eeprom_chip().memory());
  if (faults) std::fprintf(stderr, "magtrack-fw-sim: %s\n", faults->report().c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = parse_options(argc, argv);
  std::signal(SIGTERM, on_signal);
  std::signal(SIGINT, on_signal);
  std::signal(SIGPIPE, SIG_IGN);
  unsigned long mask = o.mask;
  const SceneFeed scene = make_feed(o, mask);
  return run(o, mask, scene);
}
