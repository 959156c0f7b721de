// Byte sources of magtrack-cli: a spec (docs/cli.md, "Sources") opened as a Transport, plus what the
// source knows about itself (a recording's metadata).
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include <magtrack/calibration.hpp>
#include <magtrack/device_client.hpp>
#include <magtrack/geometry.hpp>
#include <magtrack/recording.hpp>
#include <magtrack/transport.hpp>

namespace magtrack::cli {

struct SourceOptions {
  bool realtime = false;    // rec: pace by the recorded times; file: / -: pace at rate_hz
  double rate_hz = 0.0;     // the device's frame rate (pacing raw files with realtime)
  double speed = 1.0;       // rec: with realtime
};

struct Source {
  std::unique_ptr<Transport> transport;
  std::string spec;                       // as opened ("rec:x.mtrec", "file:x.bin", "-", a device spec)
  bool live = false;                      // a device (rows are flushed as they come)
  std::string device_id;                  // a live device's `id` reply (device_commands.cpp)
  const RecordingMetadata* recording = nullptr;  // the recording's header, for rec:
  const RecordingReader* reader = nullptr;       // its reader (damage statistics)
  DeviceStream* device = nullptr;                 // a live device: its identity, sensor map, temperature
  // The first byte read begins a frame (a device this program started, a recording that says so):
  // DecoderOptions::aligned_start. False when unknown (raw files, stdin): the decoder then discards up
  // to the first 0xFF.
  bool starts_at_frame = false;
};

// Opens `spec`: rec:PATH, file:PATH, - (stdin), a plain path (a recording when it starts like one, else a
// raw byte file), or a device spec (handed to the device layer). Throws UsageError (track.hpp) with what
// to do when it cannot.
Source open_source(const std::string& spec, const SourceOptions& options);

// The array for a run: --array FILE, else the recording's geometry, else the paper's 3 + 5 array.
// *origin says which ("--array FILE", "the recording", "default").
SensorArray choose_array(const std::string& array_file, const RecordingMetadata* recording, std::string* origin);

// The calibration for a run: --calibration FILE (or sim:SEED, the exact calibration of the simulated device
// with that seed), else the recording's calibration, else the exact one of a simulated device (its
// identity names the seed), else the nominal one (*nominal set; *origin says so).
Calibration choose_calibration(const std::string& calibration_file, const RecordingMetadata* recording,
                               const SensorArray& array, std::string* origin, bool* nominal);

}  // namespace magtrack::cli
