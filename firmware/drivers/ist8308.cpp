#include "drivers/ist8308.hpp"

namespace magtrack::fw::drivers {

namespace {
constexpr hw::BusMask bit(std::size_t b) { return static_cast<hw::BusMask>(1u << b); }
}  // namespace

Ist8308Array::Ist8308Array(hw::I2cBuses& buses, hw::Clock& clock, const Ist8308Config& config)
    : buses_(buses), clock_(clock), config_(config), osr_(config.osr), filter_(config.filter) {}

std::size_t Ist8308Array::sensor_count() const {
  std::size_t n = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) n += (map_ & bit(b)) != 0 ? 1u : 0u;
  return n;
}

void Ist8308Array::classify(const hw::I2cResult& r, SensorErrors& e) const {
  e.absent = static_cast<hw::BusMask>(e.absent | r.nacked);
  e.bus_fault = static_cast<hw::BusMask>(e.bus_fault | r.timeout | r.stuck);
}

hw::BusMask Ist8308Array::write_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value, SensorErrors& e) {
  if (buses == 0) return 0;
  const std::uint8_t bytes[2] = {reg, value};
  const hw::I2cResult r = buses_.write(buses, config_.address, bytes, 2);
  classify(r, e);
  return r.ok;
}

hw::BusMask Ist8308Array::verify_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value, SensorErrors& e) {
  if (buses == 0) return 0;
  std::uint8_t rx[hw::kMaxBuses] = {};
  const hw::I2cResult r = buses_.write_read(buses, config_.address, &reg, 1, rx, 1);
  classify(r, e);
  hw::BusMask good = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    if ((r.ok & bit(b)) == 0) continue;
    if (rx[b] == value) good = static_cast<hw::BusMask>(good | bit(b));
    else e.verify_failed = static_cast<hw::BusMask>(e.verify_failed | bit(b));
  }
  return good;
}

SensorErrors Ist8308Array::init(ist8308::Range range) {
  SensorErrors e;
  map_ = 0;
  armed_ = 0;
  range_ = range;
  const hw::BusMask wired = buses_.wired();

  // 1. Who is there.
  std::uint8_t ids[hw::kMaxBuses] = {};
  const std::uint8_t wai = ist8308::reg::kWai;
  const hw::I2cResult probe = buses_.write_read(wired, config_.address, &wai, 1, ids, 1);
  classify(probe, e);
  hw::BusMask found = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    if ((probe.ok & bit(b)) == 0) continue;
    if (ids[b] == ist8308::kDeviceId) found = static_cast<hw::BusMask>(found | bit(b));
    else e.wrong_id = static_cast<hw::BusMask>(e.wrong_id | bit(b));
  }

  // 2. Soft reset (the same routine as power-on), then the configuration.
  found = write_reg(found, ist8308::reg::kCntl3, ist8308::kSoftReset, e);
  if (found != 0) clock_.delay_ms(config_.reset_wait_ms);
  const std::uint8_t cntl1 = ist8308::filter_register(filter_);
  const auto cntl4 = static_cast<std::uint8_t>(range);
  const std::uint8_t osr = ist8308::osr_register(osr_);
  found = write_reg(found, ist8308::reg::kCntl1, cntl1, e);
  found = write_reg(found, ist8308::reg::kCntl4, cntl4, e);
  found = write_reg(found, ist8308::reg::kOsrCntl, osr, e);
  found = write_reg(found, ist8308::reg::kCntl2, ist8308::kModeStandby, e);

  // 3. Read back.
  found = verify_reg(found, ist8308::reg::kCntl1, cntl1, e);
  found = verify_reg(found, ist8308::reg::kCntl4, cntl4, e);
  found = verify_reg(found, ist8308::reg::kOsrCntl, osr, e);

  map_ = found;
  e.no_sensors = map_ == 0;
  return e;
}

SensorErrors Ist8308Array::check_mapped() const {
  SensorErrors e;
  if (map_ == 0) {
    e.no_sensors = true;
    e.not_mapped = buses_.wired();
  }
  return e;
}

SensorErrors Ist8308Array::set_range(ist8308::Range range) {
  SensorErrors e = check_mapped();
  if (e.any()) return e;
  const auto v = static_cast<std::uint8_t>(range);
  const hw::BusMask written = write_reg(map_, ist8308::reg::kCntl4, v, e);
  const hw::BusMask good = verify_reg(written, ist8308::reg::kCntl4, v, e);
  if (good == map_) range_ = range;
  return e;
}

SensorErrors Ist8308Array::set_osr(ist8308::Osr osr) {
  SensorErrors e = check_mapped();
  if (e.any()) return e;
  const std::uint8_t v = ist8308::osr_register(osr);
  const hw::BusMask written = write_reg(map_, ist8308::reg::kOsrCntl, v, e);
  const hw::BusMask good = verify_reg(written, ist8308::reg::kOsrCntl, v, e);
  if (good == map_) osr_ = osr;
  return e;
}

SensorErrors Ist8308Array::set_filter(ist8308::Filter filter) {
  SensorErrors e = check_mapped();
  if (e.any()) return e;
  const std::uint8_t v = ist8308::filter_register(filter);
  const hw::BusMask written = write_reg(map_, ist8308::reg::kCntl1, v, e);
  const hw::BusMask good = verify_reg(written, ist8308::reg::kCntl1, v, e);
  if (good == map_) filter_ = filter;
  return e;
}

SensorErrors Ist8308Array::trigger() {
  SensorErrors e = check_mapped();
  if (e.any()) return e;
  armed_ = write_reg(map_, ist8308::reg::kCntl2, ist8308::kModeSingle, e);
  return e;
}

SensorErrors Ist8308Array::read(Ist8308Samples& out) {
  SensorErrors e = check_mapped();
  if (e.any()) return e;
  constexpr std::size_t kBytes = 7;  // STAT, XL, XH, YL, YH, ZL, ZH
  std::uint8_t rx[hw::kMaxBuses * kBytes] = {};
  const std::uint8_t stat = ist8308::reg::kStat;
  const hw::I2cResult r = buses_.write_read(map_, config_.address, &stat, 1, rx, kBytes);
  classify(r, e);
  const hw::BusMask armed = armed_;
  armed_ = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    if ((r.ok & bit(b)) == 0) continue;
    const std::uint8_t* p = rx + b * kBytes;
    if ((p[0] & ist8308::kStatDrdy) == 0 || (armed & bit(b)) == 0) {
      e.not_ready = static_cast<hw::BusMask>(e.not_ready | bit(b));
      continue;
    }
    auto word = [p](std::size_t i) { return static_cast<std::int16_t>(static_cast<std::uint16_t>(p[i] | (p[i + 1] << 8))); };
    out[b] = {word(1), word(3), word(5)};
  }
  return e;
}

}  // namespace magtrack::fw::drivers
