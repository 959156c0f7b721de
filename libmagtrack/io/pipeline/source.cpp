#include "magtrack/source.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <fmt/format.h>

#include <array>
#include <bit>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "magtrack/calibration_file.hpp"
#include "magtrack/error.hpp"
#include "magtrack/file_transport.hpp"
#include "magtrack/sim_device.hpp"

namespace magtrack {
namespace {

SensorMap ids_of_array(const SensorArray& array) {
  SensorMap m = 0;
  for (const SensorPlacement& s : array.sensors) m |= SensorMap{1} << static_cast<unsigned>(s.id);
  return m;
}

SensorMap ids_of_calibration(const Calibration& c) {
  SensorMap m = 0;
  for (std::size_t k = 0; k < c.size(); ++k)
    m |= SensorMap{1} << static_cast<unsigned>(c.ids.empty() ? static_cast<int>(k) : c.ids[k]);
  return m;
}

// A device, opened and started. The identity of a simulated board names its seed (sim_device.hpp), so a
// recording of it keeps what its exact calibration needs.
Source open_device(const std::string& spec, const SourceOptions& options) {
  Source s;
  s.spec = spec;
  s.live = true;
  try {
    auto stream = std::make_unique<DeviceStream>(open_transport(spec, options.transport));
    s.device_id = stream->identity();
    s.device = stream.get();
    s.starts_at_frame = true;  // DeviceStream hands out what follows its own `ok start` reply
    s.transport = std::move(stream);
  } catch (const Error& e) {
    throw Error(e.what(), ErrorKind::kUnavailable);
  }
  s.simulated_seed = simulated_seed_of_spec(spec);
  if (s.simulated_seed) s.device_id = fmt::format("magtrack-sim seed {} ({}, {})", *s.simulated_seed, s.device_id, spec);
  return s;
}

// The specs that name a file: rec:, file:, -, or a plain path to a regular file.
std::string file_spec_of(const std::string& spec) {
  if (is_file_spec(spec)) return spec;
  std::error_code ec;
  if (std::filesystem::is_regular_file(spec, ec)) return (is_recording_file(spec) ? "rec:" : "file:") + spec;
  return {};
}

Calibration check_ids(Calibration c, const SensorArray& array, const std::string& what) {
  for (const SensorPlacement& s : array.sensors) {
    bool found = false;
    for (std::size_t k = 0; k < c.size(); ++k) found = found || (c.ids.empty() ? static_cast<int>(k) : c.ids[k]) == s.id;
    if (!found)
      throw Error(fmt::format("{} has no sensor with id {} of the array '{}'; give the matching SessionOptions::array_file or SessionOptions::calibration_file",
                              what, s.id, array.name));
  }
  return c;
}

Calibration exact_for_seed(const SensorArray& array, std::uint64_t seed) {
  return sim::exact_calibration(sim::SyntheticArray::with_random_errors(array, seed));
}

}  // namespace

bool SourceOptions::IsValid(std::string* why) const {
  auto bad = [&](const char* text) {
    if (why != nullptr) *why = text;
    return false;
  };
  if (!(rate_hz >= 0.0) || !std::isfinite(rate_hz)) return bad("SourceOptions::rate_hz must be zero (unknown) or a positive number");
  if (!(speed > 0.0) || !std::isfinite(speed)) return bad("SourceOptions::speed must be a positive number");
  if (!transport.IsValid(why)) return false;
  return true;
}

bool is_device_spec(std::string_view spec) {
  try {
    const TransportSpec::Kind k = parse_transport_spec(spec).kind;
    return k != TransportSpec::Kind::kFile && k != TransportSpec::Kind::kStdin && k != TransportSpec::Kind::kRecording;
  } catch (const Error&) {
    return false;
  }
}

bool is_recording_file(const std::string& path) {
  // Only a regular file is looked into: opening a FIFO would wait for a writer (O_NONBLOCK prevents it).
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) return false;
  struct stat st {};
  std::array<char, 8> magic{};
  const bool regular = ::fstat(fd, &st) == 0 && S_ISREG(st.st_mode);
  const ssize_t n = regular ? ::read(fd, magic.data(), magic.size()) : 0;
  ::close(fd);
  return n == 8 && static_cast<unsigned char>(magic[0]) == 0x89 && std::string_view(magic.data() + 1, 5) == "MTREC";
}

std::vector<std::filesystem::path> files_read_by_source(std::string_view spec) {
  // A plain path (track x.mtrec) becomes the spec open_source would open it as: one rule for both.
  const std::string file_spec = file_spec_of(std::string(spec));
  TransportSpec parsed;
  try {
    parsed = parse_transport_spec(file_spec.empty() ? spec : std::string_view(file_spec));
  } catch (const Error&) {
    return {};  // no source open_source opens: it reads nothing
  }
  switch (parsed.kind) {
    case TransportSpec::Kind::kFile:
    case TransportSpec::Kind::kRecording:
    case TransportSpec::Kind::kTty: return {parsed.path};
    case TransportSpec::Kind::kStdin: return {"/dev/stdin"};  // whatever file stdin is (track - < x.mtrec)
    case TransportSpec::Kind::kSim:
      for (std::size_t i = 0; i + 1 < parsed.args.size(); ++i)
        if (parsed.args[i] == "--eeprom") return {parsed.args[i + 1]};
      for (const std::string& a : parsed.args)
        if (a.starts_with("--eeprom=")) return {a.substr(9)};
      return {};
    default: return {};
  }
}

std::optional<std::uint64_t> simulated_seed_of_spec(std::string_view spec) {
  TransportSpec parsed;
  try {
    parsed = parse_transport_spec(spec);
  } catch (const Error&) {
    return std::nullopt;
  }
  if (parsed.kind != TransportSpec::Kind::kSim) return std::nullopt;
  std::string scene = "rotating";
  std::uint64_t seed = 1;
  const std::vector<std::string>& a = parsed.args;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const bool has_value = i + 1 < a.size();
    if (a[i] == "--scene" && has_value) scene = a[++i];
    else if (a[i].starts_with("--scene=")) scene = a[i].substr(8);
    else if ((a[i] == "--seed" && has_value) || a[i].starts_with("--seed=")) {
      const std::string v = a[i] == "--seed" ? a[++i] : a[i].substr(7);
      const auto [end, ec] = std::from_chars(v.data(), v.data() + v.size(), seed);
      if (ec != std::errc{} || end != v.data() + v.size()) return std::nullopt;  // the board refuses it too
    }
  }
  if (scene != "paper-circle" && scene != "tumble") return std::nullopt;  // the synthetic model's scenes
  return seed;
}

Source open_source(const std::string& spec, const SourceOptions& options) {
  std::string why;
  if (!options.IsValid(&why)) throw Error("open_source: " + why);
  if (spec.empty()) throw Error("no source given; name one: rec:FILE, file:FILE, - (stdin) or a device (docs/cli.md)");
  const std::string file_spec = file_spec_of(spec);
  if (file_spec.empty()) {
    if (is_device_spec(spec)) return open_device(spec, options);
    throw Error(fmt::format("'{}' is no file and no source this build opens; use rec:FILE (a recording), "
                            "file:FILE (raw bytes), - (stdin), a device (usb, usb:SERIAL, tty:/dev/ttyACM0, "
                            "tcp:HOST:PORT, exec:CMD, sim; docs/devices.md), or a simulation (SessionOptions::simulation)",
                            spec));
  }
  FileSourceOptions fo = options.transport.file;
  fo.realtime = options.realtime;
  fo.speed = options.speed;
  if (options.realtime && !file_spec.starts_with("rec:")) {
    if (!(options.rate_hz > 0.0)) throw Error("SourceOptions::realtime on a raw byte stream needs SourceOptions::rate_hz (the frames carry no times)");
    fo.frame_rate_hz = options.rate_hz;
  }
  Source s;
  s.spec = file_spec;
  s.transport = open_file_transport(file_spec, fo);
  if (auto* replay = dynamic_cast<RecordingReplay*>(s.transport.get())) {
    s.recording = &replay->metadata();
    s.reader = &replay->reader();
    s.starts_at_frame = s.recording->starts_at_frame;
    s.device_id = s.recording->device_id;
    s.simulated_seed = sim::simulated_device_seed(s.recording->device_id);
  }
  return s;
}

SensorArray load_array_file(const std::string& path) {
  if (path.empty()) return SensorArray::paper_3_plus_5();
  try {
    return SensorArray::load(path);
  } catch (const Error& e) {
    throw Error(fmt::format("SessionOptions::array_file: {}\n(the file format is described in docs/geometry.md; "
                            "examples/paper-3x5.json is an example)",
                            e.what()));
  }
}

SensorArray choose_array(const std::string& array_file, const Source& source, std::string* origin) {
  if (!array_file.empty()) {
    *origin = "--array " + array_file;
    return load_array_file(array_file);
  }
  if (source.recording != nullptr && !source.recording->geometry_json.empty()) {
    try {
      SensorArray a = SensorArray::from_json(source.recording->geometry_json);
      *origin = "the recording";
      return a;
    } catch (const Error& e) {
      throw Error(fmt::format("the recording's sensor geometry is invalid: {}; pass the array with SessionOptions::array_file", e.what()));
    }
  }
  *origin = "default";
  return SensorArray::paper_3_plus_5();
}

Calibration choose_calibration(const std::string& calibration_file, const Source& source, const SensorArray& array,
                               std::string* origin, bool* nominal) {
  *nominal = false;
  if (calibration_file.starts_with("sim:")) {
    const auto seed = sim::simulated_device_seed("magtrack-sim seed " + calibration_file.substr(4));
    if (!seed) throw Error(fmt::format("SessionOptions::calibration_file {}: sim:SEED takes a whole number", calibration_file));
    *origin = fmt::format("the simulated device's exact calibration (seed {}, --calibration sim:{})", *seed, *seed);
    return exact_for_seed(array, *seed);
  }
  if (!calibration_file.empty()) {
    Calibration c;
    try {
      c = load_calibration(calibration_file);
    } catch (const Error& e) {
      throw Error(fmt::format("SessionOptions::calibration_file: {}\n(the format is in docs/calibration.md; magtrack-calibrate makes "
                              "calibration files)",
                              e.what()));
    }
    *origin = "--calibration " + calibration_file;
    return check_ids(std::move(c), array, "SessionOptions::calibration_file " + calibration_file);
  }
  if (source.recording != nullptr && !source.recording->calibration_json.empty()) {
    Calibration c;
    try {
      c = calibration_from_json(source.recording->calibration_json);
    } catch (const Error& e) {
      throw Error(fmt::format("the recording's calibration is invalid: {}; give one with SessionOptions::calibration_file", e.what()));
    }
    *origin = "the recording's";
    return check_ids(std::move(c), array, "the recording's calibration");
  }
  if (source.simulated_seed) {
    *origin = fmt::format("the simulated device's exact calibration (seed {})", *source.simulated_seed);
    return exact_for_seed(array, *source.simulated_seed);
  }
  *nominal = true;
  *origin = "NOMINAL (datasheet sensitivity, no offsets: errors of a few % and uT; give --calibration FILE)";
  return nominal_calibration(array);
}

std::string sensor_ids(SensorMap map) {
  std::string out;
  for (unsigned b = 0; b < 64; ++b)
    if ((map >> b) & 1u) out += (out.empty() ? "" : ", ") + std::to_string(b);
  return out.empty() ? std::string("none") : out;
}

DecoderOptions device_decoder_options(const DeviceSensorMap& device, const SensorArray& array,
                                      const Calibration& calibration, std::size_t frame_sensors) {
  const SensorMap dev = device.map;
  const SensorMap arr = ids_of_array(array);
  const SensorMap cal = ids_of_calibration(calibration);
  const auto k = static_cast<std::size_t>(std::popcount(dev));
  if (dev != arr) {
    std::string what;
    if ((arr & ~dev) != 0) what += fmt::format("; the device has no sensor {} of the array", sensor_ids(arr & ~dev));
    if ((dev & ~arr) != 0) what += fmt::format("; the array has no sensor {} of the device", sensor_ids(dev & ~arr));
    throw Error(fmt::format("the device's sensor map 0x{:02X} (sensors {}) is not the array '{}' (sensors {}){}: "
                            "give SessionOptions::array_file (and SessionOptions::calibration_file) for the sensors the device has, or check its cabling "
                            "('magtrack-cli info' shows the map)",
                            dev, sensor_ids(dev), array.name, sensor_ids(arr), what));
  }
  if (dev != cal)  // choose_calibration() matched it to the array; a calibration of other ids is refused too
    throw Error(fmt::format("the calibration covers sensors {}, the device has sensors {}: give the device's "
                            "SessionOptions::calibration_file",
                            sensor_ids(cal), sensor_ids(dev)));
  if (frame_sensors != 0 && frame_sensors != k)
    throw Error(fmt::format("SessionOptions::num_sensors {}: the device sends frames of K = {} (map 0x{:02X})", frame_sensors, k, dev));
  DecoderOptions o;
  o.num_sensors = k;
  o.sensor_map = dev;
  o.aligned_start = true;
  return o;
}

DecoderOptions array_decoder_options(const SensorArray& array, std::size_t frame_sensors) {
  DecoderOptions o;
  if (frame_sensors == 0 || frame_sensors == array.size()) {
    o.num_sensors = array.size();
    o.sensor_map = ids_of_array(array);
  } else {
    o.num_sensors = frame_sensors;  // columns are slots 0..K-1
  }
  return o;
}

}  // namespace magtrack
