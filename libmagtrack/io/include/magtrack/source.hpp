// Where a run's bytes come from, and what the source knows about itself: a spec (docs/devices.md,
// docs/cli.md "Sources") opened as a Transport, or the in-process simulated array; then the sensor array
// and the calibration the run uses, chosen from what the user gave and what the source knows.
//
// Specs: rec:PATH (a recording), file:PATH (raw frame bytes), - (stdin), a plain path (a recording when
// it starts like one, else raw bytes), or a device: usb[:SERIAL], tty:/dev/..., /dev/..., tcp:HOST:PORT,
// exec:CMD ARGS..., sim[:ARGS] (magtrack-fw-sim). A device is opened, identified (`id`, `map`, `temp`),
// switched to binary frames and started (DeviceStream; stopped again when the source is closed).
//
// Session (session.hpp) does all of this for a tracking run; the pieces are public for tools that do
// something else with the bytes.
#pragma once

#include "magtrack/export.hpp"

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/calibration.hpp"
#include "magtrack/device_client.hpp"
#include "magtrack/frame_decoder.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/recording.hpp"
#include "magtrack/transport.hpp"
#include "magtrack/transports.hpp"

namespace magtrack {

struct MAGTRACK_EXPORT SourceOptions {
  bool realtime = false;   // rec: pace by the recorded times; file: / -: pace at rate_hz
  double rate_hz = 0.0;    // the device's frame rate (pacing raw files with realtime)
  double speed = 1.0;      // rec: with realtime
  TransportOptions transport;  // devices: USB, tty, TCP, process and sim settings
  bool IsValid(std::string* error = nullptr) const;
};

struct MAGTRACK_EXPORT Source {
  std::unique_ptr<Transport> transport;
  std::string spec;                        // as opened ("rec:x.mtrec", "file:x.bin", "-", a device spec)
  bool live = false;                       // a device: it never ends its stream by itself
  std::string device_id;                   // a live device's `id` reply; a simulated one's identity
  const RecordingMetadata* recording = nullptr;  // the recording's header, for rec:
  const RecordingReader* reader = nullptr;       // its reader (damage statistics)
  DeviceStream* device = nullptr;                // a live device: identity, sensor map, temperature
  // The first byte read begins a frame (a device this program started, a recording that says so):
  // DecoderOptions::aligned_start. False when unknown (raw files, stdin).
  bool starts_at_frame = false;
  // The source is a simulated device whose sensor errors come from this seed (a `sim:` board fed by the
  // synthetic sensor model, a recording of a simulated device): its exact calibration is known.
  std::optional<std::uint64_t> simulated_seed;
};

// Opens `spec`. Throws magtrack::Error: kInvalidInput for a spec or file that cannot be used (with what
// to do), kUnavailable for a device that cannot be opened or does not answer.
MAGTRACK_EXPORT Source open_source(const std::string& spec, const SourceOptions& options = {});

// True when `spec` names a live device (usb..., tty:, /dev/..., tcp:, exec:, sim...).
MAGTRACK_EXPORT bool is_device_spec(std::string_view spec);
// True when the file at `path` starts with the recording magic (docs/recording.md).
MAGTRACK_EXPORT bool is_recording_file(const std::string& path);
// The seed of the synthetic sensor errors a `sim:` spec's board uses, when its scene is fed by the
// synthetic model (--scene paper-circle or tumble; --seed N, default 1); nothing otherwise.
MAGTRACK_EXPORT std::optional<std::uint64_t> simulated_seed_of_spec(std::string_view spec);
// The files a source spec reads (rec:FILE, file:FILE, a plain path, /dev/stdin for -, the --eeprom FILE
// of a sim: board), for refuse_output_over_input (magtrack/files.hpp); none for a device (exec: included:
// what its program reads is not known) or a malformed spec.
MAGTRACK_EXPORT std::vector<std::filesystem::path> files_read_by_source(std::string_view spec);

// The array file at `path` (the paper's 3 + 5 array when empty). Throws magtrack::Error naming the file
// and where the format is described.
MAGTRACK_EXPORT SensorArray load_array_file(const std::string& path);

// The array for a run: `array_file`, else the recording's geometry, else the paper's 3 + 5 array.
// *origin says which ("--array FILE", "the recording", "default").
MAGTRACK_EXPORT SensorArray choose_array(const std::string& array_file, const Source& source, std::string* origin);

// The calibration for a run: `calibration_file` (or sim:SEED, the exact calibration of the simulated
// device with that seed), else the recording's calibration, else the exact one of a simulated source,
// else the nominal one (*nominal set; *origin says so). Its sensor ids must cover the array's.
MAGTRACK_EXPORT Calibration choose_calibration(const std::string& calibration_file, const Source& source, const SensorArray& array,
                               std::string* origin, bool* nominal);

// The decoder options for a live device's frames: its K and sensor map, aligned. Throws magtrack::Error
// when the device's sensors are not the array's and the calibration's (which ids are missing on which
// side, and what to do). `frame_sensors` (0: not given) must equal the device's K.
MAGTRACK_EXPORT DecoderOptions device_decoder_options(const DeviceSensorMap& device, const SensorArray& array,
                                      const Calibration& calibration, std::size_t frame_sensors);
// The decoder options for frames of `array` (frame_sensors 0 or the array's size: its ids as the map;
// else K = frame_sensors with columns as slots 0..K-1).
MAGTRACK_EXPORT DecoderOptions array_decoder_options(const SensorArray& array, std::size_t frame_sensors);

// "0, 1, 5" for the bits of `map` ("none" when empty).
MAGTRACK_EXPORT std::string sensor_ids(SensorMap map);

}  // namespace magtrack
