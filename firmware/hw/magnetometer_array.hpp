// An array of up to 8 three-axis magnetometers measured together: what the application needs from
// "the sensors", whatever the part and however it is wired (drivers/ist8308 is one implementation).
//
// What an implementation promises:
//   - Slot s holds at most one sensor. init() finds, identifies, configures and verifies them; the
//     sensor map is the slots whose sensor passed, K is its population. Nothing else is measured.
//   - trigger() starts one measurement on every mapped sensor at once, so the K readings of a frame are
//     taken at the same instant (paper Section 7); read() returns that measurement's raw counts.
//   - Every operation returns the per-slot errors it met (MagnetometerErrors): nothing is dropped
//     silently, and a missing or failing sensor neither blocks the others nor waits unbounded.
//   - Settings are physical (full scale in uT, samples averaged, filter strength, sample rate), never
//     the part's register codes: a request is rounded to what the part supports, settings() tells what
//     is in effect, and a setting changes only when every mapped sensor took it.
// No heap, no exceptions, like the other hw/ interfaces.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

namespace magtrack::fw::hw {

using SensorMask = std::uint8_t;  // bit s = sensor slot s
inline constexpr std::size_t kMaxSensors = 8;

struct MagnetometerErrors {
  SensorMask absent = 0;         // no answer at all
  SensorMask wrong_id = 0;       // answered, but is not the part the driver is for
  SensorMask bus_fault = 0;      // the link to the sensor failed (e.g. I2C clock stretching timeout, SDA stuck)
  SensorMask verify_failed = 0;  // configuration read back differs from what was written, or never settled
  SensorMask not_ready = 0;      // read without a finished measurement of the last trigger()
  SensorMask not_mapped = 0;     // operation before init, or on no sensor at all
  constexpr SensorMask all() const {
    return static_cast<SensorMask>(absent | wrong_id | bus_fault | verify_failed | not_ready | not_mapped);
  }
  constexpr bool any() const { return all() != 0 || no_sensors; }
  bool no_sensors = false;       // the sensor map is empty
};

struct MagneticSample {
  std::int16_t x = 0, y = 0, z = 0;  // raw counts; their scale follows from the full scale
};
using MagneticSamples = std::array<MagneticSample, kMaxSensors>;  // indexed by slot

struct MagnetometerSettings {
  std::uint16_t full_scale_ut = 0;  // measuring range, +- uT
  std::uint8_t oversampling = 1;    // samples averaged into one measurement
  std::uint8_t filter_level = 0;    // noise suppression: 0 off .. kMaxFilterLevel strongest
};
inline constexpr std::uint8_t kMaxFilterLevel = 3;

class MagnetometerArray {
 public:
  virtual ~MagnetometerArray() = default;

  // Finds the sensors and configures them with the current settings; builds the sensor map anew
  // (a sensor that fails any step is left out of it, with its error).
  [[nodiscard]] virtual MagnetometerErrors init() = 0;

  // Each setting goes to every mapped sensor and is verified.
  // The narrowest range that covers +- ut (the widest when none does).
  [[nodiscard]] virtual MagnetometerErrors set_full_scale_ut(std::uint16_t ut) = 0;
  // The highest ratio the part supports that does not exceed `ratio` (the lowest when none).
  [[nodiscard]] virtual MagnetometerErrors set_oversampling(std::uint8_t ratio) = 0;
  // 0 (off) .. kMaxFilterLevel; a part with fewer levels takes the nearest it has.
  [[nodiscard]] virtual MagnetometerErrors set_filter_level(std::uint8_t level) = 0;
  // The least noisy settings whose measurement finishes, with margin, within one period of rate_hz
  // (the measurement triggered one period earlier is then done when it is read).
  [[nodiscard]] virtual MagnetometerErrors set_sample_rate_hz(std::uint16_t rate_hz) = 0;
  virtual MagnetometerSettings settings() const = 0;

  // Starts one measurement on every mapped sensor at once.
  [[nodiscard]] virtual MagnetometerErrors trigger() = 0;
  // Waits out what is left of the measurement since the last trigger() when that is at most
  // max_wait_us; otherwise (done, nothing triggered, or more left) returns at once.
  virtual void wait_for_conversion(std::uint32_t max_wait_us) = 0;
  // How long one triggered measurement takes with the current settings, rounded up.
  virtual std::uint32_t conversion_ms() const = 0;
  // The last trigger()'s measurement of every mapped sensor: out[s] is valid for the slots in
  // sensor_map() & ~errors.all(). A sensor whose last trigger failed is not_ready.
  [[nodiscard]] virtual MagnetometerErrors read(MagneticSamples& out) = 0;

  virtual SensorMask sensor_map() const = 0;
  std::size_t sensor_count() const {
    std::size_t n = 0;
    for (SensorMask m = sensor_map(); m != 0; m = static_cast<SensorMask>(m & (m - 1u))) ++n;
    return n;
  }
  // Measurements lost because the next one finished before they were read, summed over the sensors
  // since boot.
  virtual std::uint32_t data_overruns() const = 0;

 protected:
  MagnetometerArray() = default;
  MagnetometerArray(const MagnetometerArray&) = default;
  MagnetometerArray& operator=(const MagnetometerArray&) = default;
};

}  // namespace magtrack::fw::hw
