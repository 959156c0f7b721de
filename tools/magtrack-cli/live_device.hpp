// What `track` takes from a live device (docs/cli.md, "Live devices"): its sensor map, checked against
// the array and the calibration before any frame is decoded, and its temperature, asked before the
// stream starts and again every few seconds while it runs, for the calibration's temperature alert.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>

#include <magtrack/calibration.hpp>
#include <magtrack/device_client.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/geometry.hpp>

namespace magtrack::cli {

// The decoder options for the device's frames: its K and sensor map, aligned (DeviceStream starts at a
// frame boundary). Throws UsageError (track.hpp) when the device's sensors are not the array's and the
// calibration's: which ids the device lacks and which it has that they do not know, and what to do.
// `frame_sensors` (--sensors, 0: not given) must equal the device's K.
DecoderOptions device_decoder_options(const DeviceSensorMap& device, const SensorArray& array,
                                      const Calibration& calibration, std::size_t frame_sensors);

// "0, 1, 5" for the bits of `map`.
std::string sensor_ids(SensorMap map);

// Asks the device's temperature every `interval` while frames stream (a `temp` command; DeviceStream
// takes the reply out of the stream, no frame is lost) and re-checks it against the calibration. Call
// poll() once per read of the stream: it compares the time and, rarely, writes one command line.
class TemperatureWatch {
 public:
  // interval <= 0: never asks (only the temperature read before `start` counts).
  TemperatureWatch(DeviceStream& device, const Calibration& calibration, std::chrono::milliseconds interval);

  // True when a new reading arrived since the last call; check() is then up to date.
  bool poll(std::chrono::steady_clock::time_point now);
  const TemperatureCheck& check() const noexcept { return check_; }
  // "read 12 times while streaming (last 31.2 C)", or why not.
  std::string describe() const;

 private:
  DeviceStream& device_;
  const Calibration& calibration_;
  std::chrono::milliseconds interval_;
  std::chrono::steady_clock::time_point next_;
  std::uint64_t seen_answers_ = 0;
  bool write_failed_ = false;
  TemperatureCheck check_;
};

}  // namespace magtrack::cli
