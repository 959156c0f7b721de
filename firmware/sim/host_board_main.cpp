// magtrack-fw-sim: the firmware application on the simulated board as a program. Commands on stdin,
// replies and frames on stdout, in real time: a stand-in device for host tools and demos.
//   magtrack-fw-sim [--sensors MASK] [--seconds N] [--scene rotating|paper-circle] [--seed N] [--eeprom FILE]
//                   [--temperature DEGC] [--temperature-ramp DEGC_PER_S]
// --eeprom FILE keeps the simulated 24M01's contents in FILE (loaded at start if it exists, saved at
// exit), so a calibration recording outlives the process like it outlives a power cycle.
// --temperature gives the board a thermometer reading DEGC at start, changing by --temperature-ramp per
// second (without --temperature it has none: `temp` answers "err no temperature").
// --scene paper-circle (only when built inside the magtrack tree) feeds the sensors from libmagtrack's
// synthetic sensor model: the paper's 3 + 5 array with random sensor errors, the magnet on the
// paper's Fig. 5 circle; sensor id k sits on bus k.
#include <fcntl.h>
#include <poll.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <memory>
#include <string>
#include <thread>

#include "sim/host_board.hpp"
#include "util/ring_buffer.hpp"

#ifdef MAGTRACK_FW_SIM_WITH_LIBRARY
#include "sim/library_feed.hpp"
#endif

namespace {

using namespace magtrack::fw;

[[noreturn]] void usage(const char* why) {
  std::fprintf(stderr,
               "magtrack-fw-sim: %s\n"
               "usage: magtrack-fw-sim [--sensors MASK] [--seconds N] [--scene rotating|paper-circle] [--seed N] "
               "[--eeprom FILE] [--temperature DEGC] [--temperature-ramp DEGC_PER_S]\n",
               why);
  std::exit(2);
}

// Loads the EEPROM image; a missing file is an erased chip, a file of another size an error.
void load_eeprom(const std::string& path, std::vector<std::uint8_t>& mem) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return;
  const std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (bytes.size() != mem.size())
    usage(("--eeprom " + path + ": " + std::to_string(bytes.size()) + " bytes, expected " + std::to_string(mem.size()))
              .c_str());
  mem = bytes;
}

void save_eeprom(const std::string& path, const std::vector<std::uint8_t>& mem) {
  const std::string tmp = path + ".tmp";
  std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char*>(mem.data()), static_cast<std::streamsize>(mem.size()));
  out.close();
  if (!out || std::rename(tmp.c_str(), path.c_str()) != 0)
    std::fprintf(stderr, "magtrack-fw-sim: cannot save the EEPROM to %s\n", path.c_str());
}

}  // namespace

int main(int argc, char** argv) {
  unsigned long mask = 0xFF;
  double seconds = 0;  // 0: until stdin closes
  std::string scene = "rotating";
  unsigned long long seed = 1;
  std::string eeprom_file;
  bool have_temperature = false;
  double temperature_c = 0.0, ramp_c_per_s = 0.0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (i + 1 >= argc) usage(("missing value after " + a).c_str());
    const char* v = argv[++i];
    if (a == "--sensors") mask = std::strtoul(v, nullptr, 0);
    else if (a == "--seconds") seconds = std::strtod(v, nullptr);
    else if (a == "--scene") scene = v;
    else if (a == "--seed") seed = std::strtoull(v, nullptr, 0);
    else if (a == "--eeprom") eeprom_file = v;
    else if (a == "--temperature") have_temperature = true, temperature_c = std::strtod(v, nullptr);
    else if (a == "--temperature-ramp") ramp_c_per_s = std::strtod(v, nullptr);
    else usage(("unknown option " + a).c_str());
  }
  if (mask == 0 || mask > 0xFF) usage("--sensors must be a bus mask 0x01..0xFF");

  std::unique_ptr<sim::SensorFeed> feed;
  if (scene == "rotating") {
    feed = std::make_unique<sim::RotatingFieldFeed>();
  } else if (scene == "paper-circle") {
#ifdef MAGTRACK_FW_SIM_WITH_LIBRARY
    auto library = std::make_unique<sim::LibraryFeed>(seed);
    mask = library->buses();
    feed = std::move(library);
#else
    usage("--scene paper-circle needs libmagtrack (build inside the magtrack tree)");
#endif
  } else {
    usage(("unknown scene " + scene).c_str());
  }
  (void)seed;

  auto io = std::make_unique<util::RingTransport<8192, 1024>>();
  sim::HostBoard host(*io, static_cast<hw::BusMask>(mask), *feed);
  if (!eeprom_file.empty()) load_eeprom(eeprom_file, host.eeprom_chip().memory());
  if (have_temperature) host.thermometer().set(temperature_c, ramp_c_per_s);
  ::fcntl(STDIN_FILENO, F_SETFL, ::fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);

  const auto start = std::chrono::steady_clock::now();
  bool input_open = true;
  bool output_open = true;
  while (output_open) {
    const auto elapsed = std::chrono::steady_clock::now() - start;
    const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(elapsed).count();
    if (seconds > 0 && static_cast<double>(ms) >= seconds * 1000.0) break;
    if (seconds <= 0 && !input_open) break;

    if (input_open) {
      std::uint8_t in[256];
      const ssize_t n = ::read(STDIN_FILENO, in, sizeof in);
      if (n > 0) io->host_send(in, static_cast<std::size_t>(n));
      else if (n == 0) input_open = false;
    }
    host.step(static_cast<std::uint32_t>(ms));
    std::uint8_t out[1024];
    for (std::size_t n; (n = io->host_receive(out, sizeof out)) != 0;) {
      if (std::fwrite(out, 1, n, stdout) != n) {  // the reader went away
        output_open = false;
        break;
      }
    }
    std::fflush(stdout);
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  if (!eeprom_file.empty()) save_eeprom(eeprom_file, host.eeprom_chip().memory());
  return 0;
}
