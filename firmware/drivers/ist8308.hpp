// IST8308 driver for an array of sensors, one per parallel I2C bus, all talked to at once.
//
// Configuration (Ist8308Config) is read-only and set at build time; the mutable state (sensor map,
// range, whether init succeeded) lives in the driver. Every operation returns the per-bus errors it
// met (SensorErrors): nothing is dropped silently, nothing blocks on a missing sensor.
// Measurements use single-measurement mode triggered on all sensors by one parallel write, so the
// K readings of a frame are taken at the same instant (paper Section 7).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

#include "drivers/ist8308_regs.hpp"
#include "hw/clock.hpp"
#include "hw/i2c_buses.hpp"

namespace magtrack::fw::drivers {

struct Ist8308Config {
  std::uint8_t address = ist8308::kAddress;
  ist8308::Osr osr = ist8308::Osr::k8;           // initial ratio (set_osr changes it): up to 200 Sa/s
  ist8308::Filter filter = ist8308::Filter::kOff;
  std::uint32_t reset_timeout_ms = ist8308::kResetMaxMs;  // SRST is polled every ms for this long
};

struct SensorErrors {
  hw::BusMask absent = 0;         // no acknowledge
  hw::BusMask wrong_id = 0;       // acknowledged, but WAI is not an IST8308
  hw::BusMask bus_fault = 0;      // clock stretching timeout or SDA stuck low
  hw::BusMask verify_failed = 0;  // configuration read back differs from what was written
  hw::BusMask not_ready = 0;      // read without a finished measurement (DRDY clear)
  hw::BusMask not_mapped = 0;     // operation before init, or on no sensor at all
  constexpr hw::BusMask all() const {
    return static_cast<hw::BusMask>(absent | wrong_id | bus_fault | verify_failed | not_ready | not_mapped);
  }
  constexpr bool any() const { return all() != 0 || no_sensors; }
  bool no_sensors = false;        // the sensor map is empty
};

struct Ist8308Sample {
  std::int16_t x = 0, y = 0, z = 0;  // raw counts (see ist8308::counts_per_10ut)
};
using Ist8308Samples = std::array<Ist8308Sample, hw::kMaxBuses>;  // indexed by bus

class Ist8308Array {
 public:
  Ist8308Array(hw::I2cBuses& buses, hw::Clock& clock, const Ist8308Config& config);

  // Probes every wired bus (WAI), soft-resets the IST8308s found (polling SRST until the reset
  // routine is done, bounded), takes them out of suspend (ACTR), configures them, reads the
  // configuration back and builds the sensor map of the ones that passed. A sensor whose reset does
  // not finish or whose suspend bit does not clear is verify_failed.
  [[nodiscard]] SensorErrors init(ist8308::Range range);
  // Writes the range to every mapped sensor (and verifies it).
  [[nodiscard]] SensorErrors set_range(ist8308::Range range);
  // Writes the over-sampling ratio to every mapped sensor (and verifies it).
  [[nodiscard]] SensorErrors set_osr(ist8308::Osr osr);
  // Writes the noise suppression filter to every mapped sensor (and verifies it); init keeps it.
  [[nodiscard]] SensorErrors set_filter(ist8308::Filter filter);
  // Starts one measurement on every mapped sensor at once.
  [[nodiscard]] SensorErrors trigger();
  // Waits out what is left of the conversion time since the last trigger() when that is at most
  // max_wait_us (nothing once it has passed, when nothing is armed, or when more is left: a ratio too
  // slow for the rate must not stall the loop): a read that comes early, after a late tick, then finds
  // the measurement done instead of losing the frame.
  void wait_for_conversion(std::uint32_t max_wait_us);
  // Reads STAT and X/Y/Z of every mapped sensor at once; out[b] is valid for buses in map & ~errors.
  // A sensor whose last trigger() failed is not_ready even if it still holds older, unread data.
  [[nodiscard]] SensorErrors read(Ist8308Samples& out);

  hw::BusMask sensor_map() const { return map_; }
  std::size_t sensor_count() const;
  ist8308::Range range() const { return range_; }
  ist8308::Osr osr() const { return osr_; }
  ist8308::Filter filter() const { return filter_; }
  // How long a triggered measurement takes with the current ratio (one-shot reads wait this long).
  std::uint32_t conversion_ms() const { return ist8308::conversion_ms(osr_); }
  const Ist8308Config& config() const { return config_; }
  // Readings whose STAT had DOR set (a measurement finished before the previous one was read, so
  // one was lost), summed over the sensors since boot.
  std::uint32_t data_overruns() const { return data_overruns_; }

 private:
  void classify(const hw::I2cResult& r, SensorErrors& e) const;
  hw::BusMask write_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value, SensorErrors& e);
  hw::BusMask verify_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value, SensorErrors& e);
  SensorErrors check_mapped() const;
  hw::BusMask soft_reset(hw::BusMask buses, SensorErrors& e);
  hw::BusMask clear_bits(hw::BusMask buses, std::uint8_t reg, std::uint8_t bits, SensorErrors& e);
  hw::BusMask read_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t* values, SensorErrors& e);

  hw::I2cBuses& buses_;
  hw::Clock& clock_;
  const Ist8308Config& config_;
  hw::BusMask map_ = 0;
  hw::BusMask armed_ = 0;  // sensors that accepted the last trigger and were not read since
  std::uint32_t triggered_us_ = 0;  // when the last trigger's write ended
  std::uint32_t data_overruns_ = 0;
  ist8308::Range range_ = ist8308::Range::k500uT;
  ist8308::Osr osr_;
  ist8308::Filter filter_;
};

}  // namespace magtrack::fw::drivers
