#include "source.hpp"

#include <fmt/format.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <magtrack/calibration_file.hpp>
#include <magtrack/error.hpp>
#include <magtrack/file_transport.hpp>

#include "device_commands.hpp"
#include "exact_calibration.hpp"
#include "track.hpp"

namespace magtrack::cli {
namespace {

// True when the file at `path` starts with the recording magic (docs/recording.md).
bool looks_like_recording(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::array<char, 8> magic{};
  in.read(magic.data(), magic.size());
  return in.gcount() == 8 && static_cast<unsigned char>(magic[0]) == 0x89 && std::string_view(magic.data() + 1, 5) == "MTREC";
}

}  // namespace

Source open_source(const std::string& spec_in, const SourceOptions& options) {
  std::string spec = spec_in;
  if (spec.empty()) throw UsageError("no source given; name one: rec:FILE, file:FILE, - (stdin) or a device (docs/cli.md)");
  if (!is_file_spec(spec)) {
    std::error_code ec;
    if (std::filesystem::is_regular_file(spec, ec)) {
      spec = (looks_like_recording(spec) ? "rec:" : "file:") + spec;
    } else if (is_device_spec(spec)) {
      return open_device_source(spec);
    } else {
      throw UsageError(fmt::format("'{}' is no file and no source this build opens; use rec:FILE (a recording), "
                                   "file:FILE (raw bytes), - (stdin), a device (usb, usb:SERIAL, tty:/dev/ttyACM0, "
                                   "tcp:HOST:PORT, exec:CMD, sim; docs/devices.md), or --simulate (docs/cli.md, Sources)",
                                   spec));
    }
  }
  FileSourceOptions fo;
  fo.realtime = options.realtime;
  fo.speed = options.speed;
  if (options.realtime && !spec.starts_with("rec:")) {
    if (!(options.rate_hz > 0.0))
      throw UsageError("--realtime on a raw byte stream needs --rate HZ (the frames carry no times)");
    fo.frame_rate_hz = options.rate_hz;
  }
  Source s;
  s.spec = spec;
  try {
    s.transport = open_file_transport(spec, fo);
  } catch (const Error& e) {
    throw UsageError(e.what());
  }
  if (auto* replay = dynamic_cast<RecordingReplay*>(s.transport.get())) {
    s.recording = &replay->metadata();
    s.reader = &replay->reader();
    s.starts_at_frame = s.recording->starts_at_frame;
  }
  return s;
}

SensorArray choose_array(const std::string& array_file, const RecordingMetadata* recording, std::string* origin) {
  if (!array_file.empty()) {
    *origin = "--array " + array_file;
    return load_array(array_file);
  }
  if (recording != nullptr && !recording->geometry_json.empty()) {
    try {
      SensorArray a = SensorArray::from_json(recording->geometry_json);
      *origin = "the recording";
      return a;
    } catch (const Error& e) {
      throw UsageError(fmt::format("the recording's sensor geometry is invalid: {}; pass the array with --array FILE",
                                   e.what()));
    }
  }
  *origin = "default";
  return SensorArray::paper_3_plus_5();
}

Calibration choose_calibration(const std::string& calibration_file, const RecordingMetadata* recording,
                               const SensorArray& array, std::string* origin, bool* nominal) {
  *nominal = false;
  if (calibration_file.starts_with("sim:")) {
    const auto seed = simulated_device_seed("magtrack-sim seed " + calibration_file.substr(4));
    if (!seed) throw UsageError(fmt::format("--calibration {}: sim:SEED takes a whole number", calibration_file));
    *origin = fmt::format("the simulated device's exact calibration (seed {}, --calibration sim:{})", *seed, *seed);
    return exact_calibration(sim::SyntheticArray::with_random_errors(array, *seed));
  }
  auto check_ids = [&](Calibration c, const std::string& what) {
    for (const SensorPlacement& s : array.sensors) {
      bool found = false;
      for (std::size_t k = 0; k < c.size(); ++k) found = found || (c.ids.empty() ? static_cast<int>(k) : c.ids[k]) == s.id;
      if (!found)
        throw UsageError(fmt::format("{} has no sensor with id {} of the array '{}'; give the matching --array or "
                                     "--calibration", what, s.id, array.name));
    }
    return c;
  };
  if (!calibration_file.empty()) {
    Calibration c;
    try {
      c = load_calibration(calibration_file);
    } catch (const Error& e) {
      throw UsageError(fmt::format("--calibration: {}\n(the format is in docs/calibration.md; magtrack-calibrate "
                                   "makes calibration files)", e.what()));
    }
    *origin = "--calibration " + calibration_file;
    return check_ids(std::move(c), "--calibration " + calibration_file);
  }
  if (recording != nullptr && !recording->calibration_json.empty()) {
    Calibration c;
    try {
      c = calibration_from_json(recording->calibration_json);
    } catch (const Error& e) {
      throw UsageError(fmt::format("the recording's calibration is invalid: {}; give one with --calibration FILE",
                                   e.what()));
    }
    *origin = "the recording's";
    return check_ids(std::move(c), "the recording's calibration");
  }
  if (recording != nullptr) {
    if (const auto seed = simulated_device_seed(recording->device_id)) {
      *origin = fmt::format("the simulated device's exact calibration (seed {})", *seed);
      return exact_calibration(sim::SyntheticArray::with_random_errors(array, *seed));
    }
  }
  *nominal = true;
  *origin = "NOMINAL (datasheet sensitivity, no offsets: errors of a few % and uT; give --calibration FILE)";
  return nominal_calibration(array);
}

}  // namespace magtrack::cli
