#include "drivers/parallel_i2c.hpp"

namespace magtrack::fw::drivers {
namespace {
constexpr hw::BusMask bit(std::size_t b) { return static_cast<hw::BusMask>(1u << b); }
constexpr unsigned kRecoveryClocks = 9;
}  // namespace

ParallelI2c::ParallelI2c(hw::GpioPort& port, hw::BitDelay& half_period, const ParallelI2cConfig& config)
    : port_(port), delay_(half_period), config_(config) {
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if (config_.sda[b] != 0 && config_.scl[b] != 0) wired_ = static_cast<hw::BusMask>(wired_ | bit(b));
}

hw::PinMask ParallelI2c::sda_of(hw::BusMask buses) const {
  hw::PinMask m = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((buses & bit(b)) != 0) m = static_cast<hw::PinMask>(m | config_.sda[b]);
  return m;
}

hw::PinMask ParallelI2c::scl_of(hw::BusMask buses) const {
  hw::PinMask m = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((buses & bit(b)) != 0) m = static_cast<hw::PinMask>(m | config_.scl[b]);
  return m;
}

void ParallelI2c::release_all() { port_.set_reset(static_cast<hw::PinMask>(sda_of(wired_) | scl_of(wired_)), 0); }

void ParallelI2c::drop(Txn& t, hw::BusMask buses, hw::BusMask& reason) {
  reason = static_cast<hw::BusMask>(reason | buses);
  t.active = static_cast<hw::BusMask>(t.active & ~buses);
}

// Releases SCL and waits (bounded) until every clocked bus sees it high: a device may stretch the clock.
void ParallelI2c::scl_release(Txn& t) {
  const hw::PinMask scl = scl_of(t.clocked);
  port_.set_reset(scl, 0);
  hw::PinMask levels = port_.read();
  for (std::uint32_t polls = 0; (levels & scl) != scl && polls < config_.stretch_timeout_polls; ++polls) {
    delay_.wait();
    levels = port_.read();
  }
  if ((levels & scl) == scl) return;
  hw::BusMask held = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((t.clocked & bit(b)) != 0 && (levels & config_.scl[b]) != config_.scl[b]) held = static_cast<hw::BusMask>(held | bit(b));
  drop(t, held, t.result.timeout);
  t.clocked = static_cast<hw::BusMask>(t.clocked & ~held);
}

void ParallelI2c::scl_low(const Txn& t) { port_.set_reset(0, scl_of(t.clocked)); }

void ParallelI2c::start(Txn& t) {
  port_.set_reset(static_cast<hw::PinMask>(sda_of(t.clocked) | scl_of(t.clocked)), 0);
  delay_.wait();
  scl_release(t);
  // Bus recovery: a device left in the middle of a read holds SDA low; clock it out (up to 9 bits).
  hw::BusMask low = 0;
  for (unsigned i = 0; i <= kRecoveryClocks; ++i) {
    const hw::PinMask levels = port_.read();
    low = 0;
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
      if ((t.active & bit(b)) != 0 && (levels & config_.sda[b]) == 0) low = static_cast<hw::BusMask>(low | bit(b));
    if (low == 0 || i == kRecoveryClocks) break;
    scl_low(t);
    delay_.wait();
    scl_release(t);
    delay_.wait();
  }
  if (low != 0) {
    drop(t, low, t.result.stuck);
    t.clocked = static_cast<hw::BusMask>(t.clocked & ~low);
  }
  port_.set_reset(0, sda_of(t.active));  // START: SDA falls while SCL is high
  delay_.wait();
  scl_low(t);
  delay_.wait();
}

void ParallelI2c::repeated_start(Txn& t) {
  port_.set_reset(sda_of(t.active), 0);
  delay_.wait();
  scl_release(t);
  delay_.wait();
  port_.set_reset(0, sda_of(t.active));
  delay_.wait();
  scl_low(t);
  delay_.wait();
}

void ParallelI2c::stop(Txn& t) {
  port_.set_reset(0, sda_of(t.clocked));
  delay_.wait();
  scl_release(t);
  delay_.wait();
  port_.set_reset(sda_of(t.clocked), 0);  // STOP: SDA rises while SCL is high
  delay_.wait();
}

void ParallelI2c::write_byte(Txn& t, std::uint8_t byte) {
  for (unsigned mask = 0x80u; mask != 0; mask >>= 1) {
    const hw::PinMask sda = sda_of(t.active);
    if ((byte & mask) != 0)
      port_.set_reset(sda, 0);
    else
      port_.set_reset(0, sda);
    delay_.wait();
    scl_release(t);
    delay_.wait();
    scl_low(t);
  }
  // Acknowledge bit: the device pulls SDA low.
  port_.set_reset(sda_of(t.active), 0);
  delay_.wait();
  scl_release(t);
  delay_.wait();
  const hw::PinMask levels = port_.read();
  hw::BusMask nak = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((t.active & bit(b)) != 0 && (levels & config_.sda[b]) != 0) nak = static_cast<hw::BusMask>(nak | bit(b));
  drop(t, nak, t.result.nacked);
  scl_low(t);
}

void ParallelI2c::read_byte(Txn& t, std::uint8_t* rx, std::size_t nrx, std::size_t index, bool ack) {
  std::array<std::uint8_t, hw::kMaxBuses> bytes{};
  port_.set_reset(sda_of(t.active), 0);
  for (int i = 0; i < 8; ++i) {
    delay_.wait();
    scl_release(t);
    delay_.wait();
    const hw::PinMask levels = port_.read();  // one sample for every bus
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
      bytes[b] = static_cast<std::uint8_t>((static_cast<unsigned>(bytes[b]) << 1u) | ((levels & config_.sda[b]) != 0 ? 1u : 0u));
    scl_low(t);
  }
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((t.active & bit(b)) != 0) rx[b * nrx + index] = bytes[b];
  // Master acknowledge (more bytes follow) or not-acknowledge (last byte).
  if (ack) port_.set_reset(0, sda_of(t.active));
  delay_.wait();
  scl_release(t);
  delay_.wait();
  scl_low(t);
  port_.set_reset(sda_of(t.active), 0);
}

hw::I2cResult ParallelI2c::finish(Txn& t) {
  stop(t);
  t.result.ok = t.active;
  return t.result;
}

hw::I2cResult ParallelI2c::write(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* data, std::size_t n) {
  Txn t;
  t.clocked = t.active = static_cast<hw::BusMask>(buses & wired_);
  if (t.active == 0) return t.result;
  start(t);
  write_byte(t, static_cast<std::uint8_t>(static_cast<unsigned>(addr7) << 1u));
  for (std::size_t i = 0; i < n && t.active != 0; ++i) write_byte(t, data[i]);
  return finish(t);
}

hw::I2cResult ParallelI2c::write_read(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* tx, std::size_t ntx,
                                      std::uint8_t* rx, std::size_t nrx) {
  Txn t;
  t.clocked = t.active = static_cast<hw::BusMask>(buses & wired_);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((buses & bit(b)) != 0)
      for (std::size_t i = 0; i < nrx; ++i) rx[b * nrx + i] = 0;
  if (t.active == 0) return t.result;
  start(t);
  if (ntx > 0) {
    write_byte(t, static_cast<std::uint8_t>(static_cast<unsigned>(addr7) << 1u));
    for (std::size_t i = 0; i < ntx && t.active != 0; ++i) write_byte(t, tx[i]);
    if (nrx > 0 && t.active != 0) repeated_start(t);
  }
  if (nrx > 0 && t.active != 0) {
    write_byte(t, static_cast<std::uint8_t>((static_cast<unsigned>(addr7) << 1u) | 1u));
    for (std::size_t i = 0; i < nrx && t.active != 0; ++i) read_byte(t, rx, nrx, i, i + 1 < nrx);
  }
  return finish(t);
}

}  // namespace magtrack::fw::drivers
