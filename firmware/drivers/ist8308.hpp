// IST8308 driver for an array of sensors, one per parallel I2C bus, all talked to at once: the
// hw::MagnetometerArray of the boards with IST8308s (sensor slot b is I2C bus b).
//
// Configuration (Ist8308Config) is read-only and set at build time; the mutable state (sensor map,
// range, over-sampling, filter) lives in the driver. Every operation returns the per-bus errors it
// met: nothing is dropped silently, nothing blocks on a missing sensor. Measurements use
// single-measurement mode triggered on all sensors by one parallel write, so the K readings of a frame
// are taken at the same instant (paper Section 7). Besides the interface's physical settings it offers
// the part's own (set_range, set_osr, set_filter), which the interface's are translated to.
#pragma once

#include <cstddef>
#include <cstdint>

#include "drivers/ist8308_regs.hpp"
#include "hw/clock.hpp"
#include "hw/i2c_buses.hpp"
#include "hw/magnetometer_array.hpp"

namespace magtrack::fw::drivers {

// Slot b is bus b: the interface's masks are the bus masks.
static_assert(hw::kMaxSensors == hw::kMaxBuses);
static_assert(sizeof(hw::SensorMask) == sizeof(hw::BusMask));

struct Ist8308Config {
  std::uint8_t address = ist8308::kAddress;
  ist8308::Osr osr = ist8308::Osr::k8;           // initial ratio (set_osr changes it): up to 200 Sa/s
  ist8308::Filter filter = ist8308::Filter::kOff;
  std::uint32_t reset_timeout_ms = ist8308::kResetMaxMs;  // SRST is polled every ms for this long
};

class Ist8308Array final : public hw::MagnetometerArray {
 public:
  Ist8308Array(hw::I2cBuses& buses, hw::Clock& clock, const Ist8308Config& config);

  // Probes every wired bus (WAI), soft-resets the IST8308s found (polling SRST until the reset
  // routine is done, bounded), takes them out of suspend (ACTR), configures them with the current
  // range, ratio and filter, reads the configuration back and builds the sensor map of the ones that
  // passed. A sensor whose reset does not finish or whose suspend bit does not clear is verify_failed.
  [[nodiscard]] hw::MagnetometerErrors init() override;
  // The same with `range` set first.
  [[nodiscard]] hw::MagnetometerErrors init(ist8308::Range range);

  // The part's own settings, each written to every mapped sensor and verified; kept only when every
  // mapped sensor took it.
  [[nodiscard]] hw::MagnetometerErrors set_range(ist8308::Range range);
  [[nodiscard]] hw::MagnetometerErrors set_osr(ist8308::Osr osr);
  // The noise suppression filter; init keeps it.
  [[nodiscard]] hw::MagnetometerErrors set_filter(ist8308::Filter filter);
  ist8308::Range range() const { return range_; }
  ist8308::Osr osr() const { return osr_; }
  ist8308::Filter filter() const { return filter_; }

  // hw::MagnetometerArray's settings, in the part's terms.
  [[nodiscard]] hw::MagnetometerErrors set_full_scale_ut(std::uint16_t ut) override {
    return set_range(ist8308::range_for_full_scale_ut(ut));
  }
  [[nodiscard]] hw::MagnetometerErrors set_oversampling(std::uint8_t ratio) override {
    return set_osr(ist8308::osr_for_ratio(ratio));
  }
  [[nodiscard]] hw::MagnetometerErrors set_filter_level(std::uint8_t level) override {
    return set_filter(ist8308::filter_for_level(level));
  }
  [[nodiscard]] hw::MagnetometerErrors set_sample_rate_hz(std::uint16_t rate_hz) override {
    return set_osr(ist8308::osr_for_rate(rate_hz));
  }
  hw::MagnetometerSettings settings() const override;

  // Starts one measurement on every mapped sensor at once.
  [[nodiscard]] hw::MagnetometerErrors trigger() override;
  // Waits out what is left of the conversion time since the last trigger() when that is at most
  // max_wait_us (nothing once it has passed, when nothing is armed, or when more is left: a ratio too
  // slow for the rate must not stall the loop): a read that comes early, after a late tick, then finds
  // the measurement done instead of losing the frame.
  void wait_for_conversion(std::uint32_t max_wait_us) override;
  // Reads STAT and X/Y/Z of every mapped sensor at once; out[b] is valid for buses in map & ~errors.
  // A sensor whose last trigger() failed is not_ready even if it still holds older, unread data.
  [[nodiscard]] hw::MagnetometerErrors read(hw::MagneticSamples& out) override;

  hw::SensorMask sensor_map() const override { return map_; }
  // How long a triggered measurement takes with the current ratio (one-shot reads wait this long).
  std::uint32_t conversion_ms() const override { return ist8308::conversion_ms(osr_); }
  const Ist8308Config& config() const { return config_; }
  // Readings whose STAT had DOR set (a measurement finished before the previous one was read, so
  // one was lost), summed over the sensors since boot.
  std::uint32_t data_overruns() const override { return data_overruns_; }

 private:
  void classify(const hw::I2cResult& r, hw::MagnetometerErrors& e) const;
  hw::BusMask write_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value, hw::MagnetometerErrors& e);
  hw::BusMask verify_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value, hw::MagnetometerErrors& e);
  hw::MagnetometerErrors check_mapped() const;
  hw::BusMask soft_reset(hw::BusMask buses, hw::MagnetometerErrors& e);
  hw::BusMask clear_bits(hw::BusMask buses, std::uint8_t reg, std::uint8_t bits, hw::MagnetometerErrors& e);
  hw::BusMask read_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t* values, hw::MagnetometerErrors& e);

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
