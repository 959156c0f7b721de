#include "sim/models/sim_ist8308.hpp"

#include <cmath>

#include "drivers/ist8308_regs.hpp"

namespace magtrack::fw::sim {
namespace ist = drivers::ist8308;

SimIst8308::SimIst8308(std::uint8_t addr7) : SimRegisterDevice(addr7) { power_on_reset(); }

void SimIst8308::power_on_reset() {
  regs_.fill(0);
  regs_[ist::reg::kWai] = ist::kDeviceId;
  regs_[ist::reg::kOsrCntl] = ist::osr_register(ist::Osr::k16);  // datasheet default
  regs_[ist::reg::kActr] = reset_actr_;
  pending_ = false;
}

// Ends a soft reset whose time has come; true while it is still running.
bool SimIst8308::resetting() {
  if (!in_reset_) return false;
  if (reset_stuck_ || (clock_ != nullptr && static_cast<std::int32_t>(clock_->now_ms() - reset_done_at_) < 0)) return true;
  in_reset_ = false;
  power_on_reset();
  return false;
}

std::int16_t SimIst8308::counts_for(double ut) const {
  const auto range = static_cast<ist::Range>(regs_[ist::reg::kCntl4] & 0x3u);
  const double counts = std::round(ut * ist::counts_per_10ut(range) / 10.0);
  const double limit = ist::full_scale_ut(range) * ist::counts_per_10ut(range) / 10.0;
  return static_cast<std::int16_t>(std::fmax(-limit, std::fmin(limit, counts)));
}

void SimIst8308::measure() {
  ++measurements_;
  if ((regs_[ist::reg::kStat] & ist::kStatDrdy) != 0) regs_[ist::reg::kStat] |= ist::kStatDor;
  const std::int16_t raw[3] = {raw_.x, raw_.y, raw_.z};
  for (std::uint8_t i = 0; i < 3; ++i) {
    const auto v = static_cast<std::uint16_t>(raw_set_ ? raw[i] : counts_for(sampled_[i]));
    regs_[static_cast<std::uint8_t>(ist::reg::kDataXL + 2 * i)] = static_cast<std::uint8_t>(v & 0xFFu);
    regs_[static_cast<std::uint8_t>(ist::reg::kDataXL + 2 * i + 1)] = static_cast<std::uint8_t>(v >> 8);
  }
  regs_[ist::reg::kStat] |= ist::kStatDrdy;
}

void SimIst8308::write_reg(std::uint8_t r, std::uint8_t v) {
  if (r == ignored_reg_ || resetting()) return;  // writes during the reset routine are lost
  switch (r) {
    case ist::reg::kWai:
    case ist::reg::kStat:
      return;  // read only
    case ist::reg::kCntl3:
      if ((v & ist::kSoftReset) != 0) {
        ++soft_resets_;
        power_on_reset();
        if (reset_stuck_ || (clock_ != nullptr && reset_ms_ > 0)) {
          in_reset_ = true;
          reset_done_at_ = clock_ != nullptr ? clock_->now_ms() + reset_ms_ : 0;
        }
      }
      return;
    case ist::reg::kCntl2:
      regs_[r] = static_cast<std::uint8_t>(v & 0x1Fu);
      if ((regs_[ist::reg::kActr] & ist::kActrSuspend) != 0) {
        regs_[r] = ist::kModeStandby;  // suspended: no measurement
        return;
      }
      if (regs_[r] == ist::kModeSingle) {
        complete_pending();  // a measurement finished before this trigger sets DRDY (and DOR if unread)
        if (source_ != nullptr) source_->field_ut(slot_, clock_ != nullptr ? clock_->now_ms() : 0, field_);
        for (int i = 0; i < 3; ++i) sampled_[i] = field_[i];
        if (clock_ == nullptr) {
          measure();
        } else {
          const auto osr = static_cast<ist::Osr>(regs_[ist::reg::kOsrCntl] & 0x7u);
          pending_ = true;
          ready_at_ = clock_->now_ms() + ist::conversion_ms(osr);
        }
        regs_[r] = ist::kModeStandby;  // back to stand-by after a single measurement
      }
      return;
    default:
      regs_[r] = v;
  }
}

void SimIst8308::complete_pending() {
  if (!pending_ || clock_ == nullptr) return;
  if (static_cast<std::int32_t>(clock_->now_ms() - ready_at_) < 0) return;
  pending_ = false;
  measure();
}

bool SimIst8308::data_ready() {
  complete_pending();
  return (regs_[ist::reg::kStat] & ist::kStatDrdy) != 0;
}

std::uint8_t SimIst8308::read_reg(std::uint8_t r) {
  if (resetting()) return r == ist::reg::kCntl3 ? ist::kSoftReset : 0;
  complete_pending();
  const std::uint8_t v = regs_[r];
  if (r == ist::reg::kDataXL + 5)  // reading the last data byte ends the read-out
    regs_[ist::reg::kStat] = static_cast<std::uint8_t>(regs_[ist::reg::kStat] & ~(ist::kStatDrdy | ist::kStatDor));
  return v;
}

}  // namespace magtrack::fw::sim
