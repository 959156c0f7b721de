#include "drivers/ist8308.hpp"

namespace magtrack::fw::drivers {

namespace {
constexpr hw::BusMask bit(std::size_t b) { return static_cast<hw::BusMask>(1u << b); }
}  // namespace

Ist8308Array::Ist8308Array(hw::I2cBuses& buses, hw::Clock& clock, const Ist8308Config& config)
    : buses_(buses), clock_(clock), config_(config), osr_(config.osr), filter_(config.filter) {}

hw::MagnetometerSettings Ist8308Array::settings() const {
  hw::MagnetometerSettings s;
  s.full_scale_ut = static_cast<std::uint16_t>(ist8308::full_scale_ut(range_));
  s.oversampling = static_cast<std::uint8_t>(ist8308::oversampling_ratio(osr_));
  s.filter_level = static_cast<std::uint8_t>(filter_);
  return s;
}

void Ist8308Array::classify(const hw::I2cResult& r, hw::MagnetometerErrors& e) const {
  e.absent = static_cast<hw::BusMask>(e.absent | r.nacked);
  e.bus_fault = static_cast<hw::BusMask>(e.bus_fault | r.timeout | r.stuck);
}

hw::BusMask Ist8308Array::write_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value,
                                    hw::MagnetometerErrors& e) {
  if (buses == 0) return 0;
  const std::uint8_t bytes[2] = {reg, value};
  const hw::I2cResult r = buses_.write(buses, config_.address, bytes, 2);
  classify(r, e);
  return r.ok;
}

// Reads one register of every bus in `buses` at once; returns the buses that answered.
hw::BusMask Ist8308Array::read_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t* values,
                                   hw::MagnetometerErrors& e) {
  if (buses == 0) return 0;
  const hw::I2cResult r = buses_.write_read(buses, config_.address, &reg, 1, values, 1);
  classify(r, e);
  return r.ok;
}

hw::BusMask Ist8308Array::verify_reg(hw::BusMask buses, std::uint8_t reg, std::uint8_t value,
                                     hw::MagnetometerErrors& e) {
  std::uint8_t rx[hw::kMaxBuses] = {};
  const hw::BusMask answered = read_reg(buses, reg, rx, e);
  hw::BusMask good = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    if ((answered & bit(b)) == 0) continue;
    if (rx[b] == value) good = static_cast<hw::BusMask>(good | bit(b));
    else e.verify_failed = static_cast<hw::BusMask>(e.verify_failed | bit(b));
  }
  return good;
}

// SRST, then CNTL3 polled once a millisecond until SRST reads 0 on every bus (the reset routine is
// done; writes before that would be lost), for at most reset_timeout_ms. Returns the buses done.
hw::BusMask Ist8308Array::soft_reset(hw::BusMask buses, hw::MagnetometerErrors& e) {
  hw::BusMask pending = write_reg(buses, ist8308::reg::kCntl3, ist8308::kSoftReset, e);
  hw::BusMask done = 0;
  for (std::uint32_t ms = 0; pending != 0; ++ms) {
    std::uint8_t cntl3[hw::kMaxBuses] = {};
    const hw::BusMask answered = read_reg(pending, ist8308::reg::kCntl3, cntl3, e);
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
      if ((answered & bit(b)) != 0 && (cntl3[b] & ist8308::kSoftReset) == 0) done = static_cast<hw::BusMask>(done | bit(b));
    pending = static_cast<hw::BusMask>(answered & ~done);
    if (pending == 0) break;
    if (ms >= config_.reset_timeout_ms) {
      e.verify_failed = static_cast<hw::BusMask>(e.verify_failed | pending);
      break;
    }
    clock_.delay_ms(1);
  }
  return done;
}

// Read-modify-write clearing `bits` of `reg` (the other bits kept, per sensor), then verified.
hw::BusMask Ist8308Array::clear_bits(hw::BusMask buses, std::uint8_t reg, std::uint8_t bits,
                                     hw::MagnetometerErrors& e) {
  std::uint8_t values[hw::kMaxBuses] = {};
  hw::BusMask todo = read_reg(buses, reg, values, e);
  hw::BusMask good = 0;
  // One parallel write per distinct value (normally one for all).
  while (todo != 0) {
    std::size_t first = 0;
    while ((todo & bit(first)) == 0) ++first;
    const auto value = static_cast<std::uint8_t>(values[first] & ~bits);
    hw::BusMask same = 0;
    for (std::size_t b = first; b < hw::kMaxBuses; ++b)
      if ((todo & bit(b)) != 0 && values[b] == values[first]) same = static_cast<hw::BusMask>(same | bit(b));
    todo = static_cast<hw::BusMask>(todo & ~same);
    good = static_cast<hw::BusMask>(good | verify_reg(write_reg(same, reg, value, e), reg, value, e));
  }
  return good;
}

hw::MagnetometerErrors Ist8308Array::init(ist8308::Range range) {
  range_ = range;
  return init();
}

hw::MagnetometerErrors Ist8308Array::init() {
  hw::MagnetometerErrors e;
  map_ = 0;
  armed_ = 0;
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

  // 2. Soft reset (the same routine as power-on), out of suspend, then the configuration.
  found = soft_reset(found, e);
  found = clear_bits(found, ist8308::reg::kActr, ist8308::kActrSuspend, e);
  const std::uint8_t cntl1 = ist8308::filter_register(filter_);
  const auto cntl4 = static_cast<std::uint8_t>(range_);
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

hw::MagnetometerErrors Ist8308Array::check_mapped() const {
  hw::MagnetometerErrors e;
  if (map_ == 0) {
    e.no_sensors = true;
    e.not_mapped = buses_.wired();
  }
  return e;
}

hw::MagnetometerErrors Ist8308Array::set_range(ist8308::Range range) {
  hw::MagnetometerErrors e = check_mapped();
  if (e.any()) return e;
  const auto v = static_cast<std::uint8_t>(range);
  const hw::BusMask written = write_reg(map_, ist8308::reg::kCntl4, v, e);
  const hw::BusMask good = verify_reg(written, ist8308::reg::kCntl4, v, e);
  if (good == map_) range_ = range;
  return e;
}

hw::MagnetometerErrors Ist8308Array::set_osr(ist8308::Osr osr) {
  hw::MagnetometerErrors e = check_mapped();
  if (e.any()) return e;
  const std::uint8_t v = ist8308::osr_register(osr);
  const hw::BusMask written = write_reg(map_, ist8308::reg::kOsrCntl, v, e);
  const hw::BusMask good = verify_reg(written, ist8308::reg::kOsrCntl, v, e);
  if (good == map_) osr_ = osr;
  return e;
}

hw::MagnetometerErrors Ist8308Array::set_filter(ist8308::Filter filter) {
  hw::MagnetometerErrors e = check_mapped();
  if (e.any()) return e;
  const std::uint8_t v = ist8308::filter_register(filter);
  const hw::BusMask written = write_reg(map_, ist8308::reg::kCntl1, v, e);
  const hw::BusMask good = verify_reg(written, ist8308::reg::kCntl1, v, e);
  if (good == map_) filter_ = filter;
  return e;
}

hw::MagnetometerErrors Ist8308Array::trigger() {
  hw::MagnetometerErrors e = check_mapped();
  if (e.any()) return e;
  armed_ = write_reg(map_, ist8308::reg::kCntl2, ist8308::kModeSingle, e);
  triggered_us_ = clock_.now_us();
  return e;
}

void Ist8308Array::wait_for_conversion(std::uint32_t max_wait_us) {
  if (armed_ == 0) return;
  const std::uint32_t conversion_us = conversion_ms() * 1000u;
  const std::uint32_t elapsed_us = clock_.now_us() - triggered_us_;  // wraps like the clock
  if (elapsed_us < conversion_us && conversion_us - elapsed_us <= max_wait_us) clock_.delay_us(conversion_us - elapsed_us);
}

hw::MagnetometerErrors Ist8308Array::read(hw::MagneticSamples& out) {
  hw::MagnetometerErrors e = check_mapped();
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
    if ((p[0] & ist8308::kStatDor) != 0) ++data_overruns_;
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
