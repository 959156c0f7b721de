// Register model of an IST8308 on a simulated bus: WAI, STAT (DRDY/DOR), data registers, ACTR
// (suspend), CNTL1..4, OSRCNTL, soft reset and single-measurement mode. With a clock, the soft reset
// takes time: SRST reads 1 and other writes are lost until it is done; a suspended part ignores
// triggers. The field it "sees" is set in microtesla (or asked from a FieldSource at each trigger) and
// converted with the configured range's sensitivity, like the part does. No heap: it also runs inside
// the QEMU image.
#pragma once

#include <cstdint>

#include "hw/clock.hpp"
#include "sim/models/sim_register_device.hpp"

namespace magtrack::fw::sim {

// The field (uT, the sensor's axes) that the sensor in `slot` sees at `now_ms`, asked when a
// measurement is triggered: a scene computed on demand rather than pushed to every sensor each tick.
class FieldSource {
 public:
  virtual ~FieldSource() = default;
  virtual void field_ut(unsigned slot, std::uint32_t now_ms, double out[3]) = 0;

 protected:
  FieldSource() = default;
  FieldSource(const FieldSource&) = default;
  FieldSource& operator=(const FieldSource&) = default;
};

class SimIst8308 final : public SimRegisterDevice {
 public:
  explicit SimIst8308(std::uint8_t addr7 = 0x0C);

  // With a clock, a triggered measurement takes the time its over-sampling ratio needs (data and
  // DRDY appear only then); without one it is instantaneous.
  void set_clock(hw::Clock* clock) { clock_ = clock; }

  void set_field_ut(double x, double y, double z) { field_[0] = x; field_[1] = y; field_[2] = z; }
  // From now on each trigger samples source->field_ut(slot, the clock's now, ...) (set_field_ut's
  // value is then overwritten); null goes back to the set field.
  void set_field_source(FieldSource* source, unsigned slot) { source_ = source; slot_ = slot; }
  // Makes the next measurements output these counts whatever the field (e.g. a glitching part).
  void set_raw_counts(std::int16_t x, std::int16_t y, std::int16_t z) { raw_ = {x, y, z}; raw_set_ = true; }
  void set_who_am_i(std::uint8_t id) { regs_[0x00] = id; }
  void set_ignore_writes_to(std::uint8_t reg) { ignored_reg_ = reg; }  // a faulty register
  // How long a soft reset takes (with a clock); a stuck part never finishes it.
  void set_reset_ms(std::uint32_t ms) { reset_ms_ = ms; }
  void set_reset_stuck(bool stuck) { reset_stuck_ = stuck; }
  // ACTR after a reset (e.g. kActrSuspend: a part that comes up suspended).
  void set_reset_actr(std::uint8_t v) { reset_actr_ = v; regs_[0x20] = v; }
  bool resetting();
  unsigned measurements() const { return measurements_; }
  // DRDY as the master would read it now (completes a measurement whose time has come).
  bool data_ready();
  unsigned soft_resets() const { return soft_resets_; }
  // Counts the part would output for `ut` in its current range.
  std::int16_t counts_for(double ut) const;

 protected:
  void write_reg(std::uint8_t r, std::uint8_t v) override;
  std::uint8_t read_reg(std::uint8_t r) override;

 private:
  void power_on_reset();
  void measure();
  void complete_pending();

  hw::Clock* clock_ = nullptr;
  FieldSource* source_ = nullptr;
  unsigned slot_ = 0;
  double sampled_[3] = {0, 0, 0};  // the field when the measurement was triggered
  bool pending_ = false;
  std::uint32_t ready_at_ = 0;
  double field_[3] = {0, 0, 0};
  struct Raw { std::int16_t x, y, z; } raw_{0, 0, 0};
  bool raw_set_ = false;
  int ignored_reg_ = -1;
  unsigned measurements_ = 0;
  unsigned soft_resets_ = 0;
  std::uint32_t reset_ms_ = 0;
  bool reset_stuck_ = false;
  bool in_reset_ = false;
  std::uint32_t reset_done_at_ = 0;
  std::uint8_t reset_actr_ = 0;
};

}  // namespace magtrack::fw::sim
