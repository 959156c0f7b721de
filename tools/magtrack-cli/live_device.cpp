#include "live_device.hpp"

#include <fmt/format.h>

#include <bit>
#include <cmath>

#include <magtrack/error.hpp>

#include "track.hpp"

namespace magtrack::cli {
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

}  // namespace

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
    throw UsageError(fmt::format("the device's sensor map 0x{:02X} (sensors {}) is not the array '{}' (sensors {}){}: "
                                 "give --array (and --calibration) for the sensors the device has, or check its "
                                 "cabling ('magtrack-cli info' shows the map)",
                                 dev, sensor_ids(dev), array.name, sensor_ids(arr), what));
  }
  if (dev != cal)  // choose_calibration() matched it to the array; a calibration of other ids is refused too
    throw UsageError(fmt::format("the calibration covers sensors {}, the device has sensors {}: give the device's "
                                 "--calibration", sensor_ids(cal), sensor_ids(dev)));
  if (frame_sensors != 0 && frame_sensors != k)
    throw UsageError(fmt::format("--sensors {}: the device sends frames of K = {} (map 0x{:02X})", frame_sensors, k, dev));
  DecoderOptions o;
  o.sensors = k;
  o.sensor_map = dev;
  o.aligned_start = true;
  return o;
}

TemperatureWatch::TemperatureWatch(DeviceStream& device, const Calibration& calibration,
                                   std::chrono::milliseconds interval)
    : device_(device), calibration_(calibration), interval_(interval), next_(std::chrono::steady_clock::now() + interval) {
  const auto& t = device_.start_temperature_c();
  check_ = check_temperature(calibration_, t ? *t : std::nan(""));
}

bool TemperatureWatch::poll(std::chrono::steady_clock::time_point now) {
  if (interval_.count() <= 0) return false;
  if (now >= next_ && !write_failed_) {
    next_ = now + interval_;
    try {
      device_.request_temperature();
    } catch (const Error&) {
      write_failed_ = true;  // the device went away: the read loop sees it as the stream ending
    }
  }
  const DeviceStream::Readings& r = device_.readings();
  if (r.answered == seen_answers_) return false;
  seen_answers_ = r.answered;
  check_ = check_temperature(calibration_, r.last_c);
  return true;
}

std::string TemperatureWatch::describe() const {
  const DeviceStream::Readings& r = device_.readings();
  const auto& start = device_.start_temperature_c();
  std::string s = start ? fmt::format("device {:.1f} C at start", *start) : std::string("the device has no thermometer");
  if (interval_.count() <= 0) return s + "; not read while streaming (--temperature-interval 0)";
  if (r.answered > 0) s += fmt::format("; read {} times while streaming, last {:.1f} C", r.answered, r.last_c);
  if (r.unavailable > 0) s += fmt::format("; {} requests refused", r.unavailable);
  if (r.unanswered > 0) s += fmt::format("; {} unanswered", r.unanswered);
  return s;
}

}  // namespace magtrack::cli
