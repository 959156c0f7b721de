// Definitions of the parallel I2C engine template (drivers/parallel_i2c.hpp). Included by the one
// translation unit of each instantiation: drivers/parallel_i2c.cpp (interfaces) and the board's.
#pragma once

#include "drivers/parallel_i2c.hpp"

namespace magtrack::fw::drivers {
namespace i2c_detail {
inline constexpr hw::BusMask bit(std::size_t b) { return static_cast<hw::BusMask>(1u << b); }
inline constexpr unsigned kRecoveryClocks = 9;

// Bus b's byte from 8 port samples (MSB first) when bus b's SDA is pin b: an 8x8 bit-matrix
// transpose in three exchange steps (1-, 2- and 4-bit blocks), some 30 instructions instead of a
// 64-step loop.
inline void transpose_samples(const hw::PinMask* samples, std::uint8_t* bytes) {
  auto row = [samples](int i) { return static_cast<std::uint32_t>(samples[i] & 0xFFu); };
  // Rows 0..3 in hi, 4..7 in lo, row 0 in the top byte; row i bit j = bus j's bit 7-i.
  std::uint32_t hi = (row(0) << 24) | (row(1) << 16) | (row(2) << 8) | row(3);
  std::uint32_t lo = (row(4) << 24) | (row(5) << 16) | (row(6) << 8) | row(7);
  auto exchange = [](std::uint32_t& v, std::uint32_t mask, unsigned shift) {
    const std::uint32_t d = (v ^ (v >> shift)) & mask;
    v ^= d ^ (d << shift);
  };
  exchange(hi, 0x00AA00AAu, 7);
  exchange(lo, 0x00AA00AAu, 7);
  exchange(hi, 0x0000CCCCu, 14);
  exchange(lo, 0x0000CCCCu, 14);
  const std::uint32_t top = (hi & 0xF0F0F0F0u) | ((lo >> 4) & 0x0F0F0F0Fu);
  const std::uint32_t bottom = ((hi << 4) & 0xF0F0F0F0u) | (lo & 0x0F0F0F0Fu);
  // Output row r holds column r (bit 7 - r of every sample): bus 7 - r.
  for (int r = 0; r < 4; ++r) {
    bytes[7 - r] = static_cast<std::uint8_t>(top >> (24 - 8 * r));
    bytes[3 - r] = static_cast<std::uint8_t>(bottom >> (24 - 8 * r));
  }
}
}  // namespace i2c_detail

template <class Port, class Waits>
BasicParallelI2c<Port, Waits>::BasicParallelI2c(Port& port, Waits& bit_waits, const ParallelI2cConfig& config)
    : port_(port), delay_(bit_waits), config_(config) {
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    if (config_.sda[b] != 0 && config_.scl[b] != 0) wired_ = static_cast<hw::BusMask>(wired_ | i2c_detail::bit(b));
    if (config_.sda[b] != 0 && config_.sda[b] != (1u << b)) sda_is_bus_pin_ = false;
  }
}

template <class Port, class Waits>
hw::PinMask BasicParallelI2c<Port, Waits>::sda_of(hw::BusMask buses) const {
  hw::PinMask m = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((buses & i2c_detail::bit(b)) != 0) m = static_cast<hw::PinMask>(m | config_.sda[b]);
  return m;
}

template <class Port, class Waits>
hw::PinMask BasicParallelI2c<Port, Waits>::scl_of(hw::BusMask buses) const {
  hw::PinMask m = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((buses & i2c_detail::bit(b)) != 0) m = static_cast<hw::PinMask>(m | config_.scl[b]);
  return m;
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::release_all() { port_.set_reset(static_cast<hw::PinMask>(sda_of(wired_) | scl_of(wired_)), 0); }

template <class Port, class Waits>
typename BasicParallelI2c<Port, Waits>::Txn BasicParallelI2c<Port, Waits>::begin(hw::BusMask buses) const {
  Txn t;
  t.clocked = t.active = static_cast<hw::BusMask>(buses & wired_);
  update_pins(t);
  return t;
}

// The per-bus loops run only here, when a bus joins or leaves, never per bit.
template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::update_pins(Txn& t) const {
  t.scl_pins = scl_of(t.clocked);
  t.sda_clocked = sda_of(t.clocked);
  t.sda_active = sda_of(t.active);
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::drop(Txn& t, hw::BusMask buses, hw::BusMask& reason) {
  if (buses == 0) return;
  reason = static_cast<hw::BusMask>(reason | buses);
  t.active = static_cast<hw::BusMask>(t.active & ~buses);
  update_pins(t);
}

// A bus that cannot be clocked any more (SCL held, SDA stuck): no SDA, no SCL, no STOP.
template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::unclock(Txn& t, hw::BusMask buses, hw::BusMask& reason) {
  if (buses == 0) return;
  t.clocked = static_cast<hw::BusMask>(t.clocked & ~buses);
  drop(t, buses, reason);
}

// Releases SCL and waits (bounded) until every clocked bus sees it high: a device may stretch the clock.
template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::scl_release(Txn& t) {
  const hw::PinMask scl = t.scl_pins;
  port_.set_reset(scl, 0);
  hw::PinMask levels = port_.read();
  if ((levels & scl) == scl) return;  // the usual case: nobody stretches
  for (std::uint32_t polls = 0; (levels & scl) != scl && polls < config_.stretch_timeout_polls; ++polls) {
    delay_.wait_low();
    levels = port_.read();
  }
  if ((levels & scl) == scl) return;
  hw::BusMask held = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((t.clocked & i2c_detail::bit(b)) != 0 && (levels & config_.scl[b]) != config_.scl[b]) held = static_cast<hw::BusMask>(held | i2c_detail::bit(b));
  unclock(t, held, t.result.timeout);
}

// One clock's high phase for a data or acknowledge bit: releases SCL, waits the high time and
// returns the port sampled at its end (every bus's bit). The same sample checks that SCL did go
// high; if a device stretches the clock, SCL is polled (bounded) and the high time waited again.
template <class Port, class Waits>
hw::PinMask BasicParallelI2c<Port, Waits>::clock_high(Txn& t) {
  port_.set_reset(t.scl_pins, 0);
  delay_.wait_high();
  const hw::PinMask levels = port_.read();
  if ((levels & t.scl_pins) == t.scl_pins) return levels;
  scl_release(t);  // polls until high or drops the buses that hold it
  delay_.wait_high();
  return port_.read();
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::scl_low(const Txn& t) { port_.set_reset(0, t.scl_pins); }

// Buses of `t.active` whose SDA reads `level` (true = high) in `levels`.
template <class Port, class Waits>
hw::BusMask BasicParallelI2c<Port, Waits>::sda_reads(const Txn& t, hw::PinMask levels, bool level) const {
  hw::BusMask m = 0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((t.active & i2c_detail::bit(b)) != 0 && ((levels & config_.sda[b]) != 0) == level) m = static_cast<hw::BusMask>(m | i2c_detail::bit(b));
  return m;
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::start(Txn& t) {
  port_.set_reset(static_cast<hw::PinMask>(t.sda_clocked | t.scl_pins), 0);
  delay_.wait_low();  // bus free time before a START
  scl_release(t);
  // Bus recovery: a device left in the middle of a read holds SDA low; clock it out (up to 9 bits).
  hw::BusMask low = 0;
  for (unsigned i = 0; i <= i2c_detail::kRecoveryClocks; ++i) {
    const hw::PinMask levels = port_.read();
    low = (levels & t.sda_active) == t.sda_active ? 0 : sda_reads(t, levels, false);
    if (low == 0 || i == i2c_detail::kRecoveryClocks) break;
    scl_low(t);
    delay_.wait_low();
    scl_release(t);
    delay_.wait_high();
  }
  unclock(t, low, t.result.stuck);
  port_.set_reset(0, t.sda_active);  // START: SDA falls while SCL is high
  delay_.wait_high();                 // hold time; the first bit's wait_low times the low phase
  scl_low(t);
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::repeated_start(Txn& t) {
  port_.set_reset(t.sda_active, 0);
  delay_.wait_low();
  scl_release(t);
  delay_.wait_high();  // setup of the repeated START
  port_.set_reset(0, t.sda_active);
  delay_.wait_high();  // hold
  scl_low(t);
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::stop(Txn& t) {
  port_.set_reset(0, t.sda_clocked);
  delay_.wait_low();
  scl_release(t);
  delay_.wait_high();                 // setup of the STOP
  port_.set_reset(t.sda_clocked, 0);  // STOP: SDA rises while SCL is high
  delay_.wait_low();                  // bus free before the next START
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::write_byte(Txn& t, std::uint8_t byte) {
  for (unsigned mask = 0x80u; mask != 0; mask >>= 1) {
    if ((byte & mask) != 0)
      port_.set_reset(t.sda_active, 0);
    else
      port_.set_reset(0, t.sda_active);
    delay_.wait_low();
    (void)clock_high(t);
    scl_low(t);
  }
  // Acknowledge bit: the device pulls SDA low.
  port_.set_reset(t.sda_active, 0);
  delay_.wait_low();
  const hw::PinMask levels = clock_high(t);
  scl_low(t);
  if ((levels & t.sda_active) != 0) drop(t, sda_reads(t, levels, true), t.result.nacked);
}

template <class Port, class Waits>
void BasicParallelI2c<Port, Waits>::read_byte(Txn& t, std::uint8_t* rx, std::size_t nrx, std::size_t index, bool ack) {
  // The 8 samples of the byte, one IDR value per bit: sorted into per-bus bytes after the byte, so
  // that the SCL high phase of a bit holds no per-bus loop.
  hw::PinMask samples[8];
  port_.set_reset(t.sda_active, 0);
  for (hw::PinMask& levels : samples) {
    delay_.wait_low();
    levels = clock_high(t);  // one sample for every bus
    scl_low(t);
  }
  // Master acknowledge (more bytes follow) or not-acknowledge (last byte).
  if (ack) port_.set_reset(0, t.sda_active);
  std::uint8_t bytes[hw::kMaxBuses] = {};
  if (sda_is_bus_pin_) {
    i2c_detail::transpose_samples(samples, bytes);
  } else {
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
      for (const hw::PinMask levels : samples)
        bytes[b] = static_cast<std::uint8_t>((static_cast<unsigned>(bytes[b]) << 1u) | ((levels & config_.sda[b]) != 0 ? 1u : 0u));
  }
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((t.active & i2c_detail::bit(b)) != 0) rx[b * nrx + index] = bytes[b];
  delay_.wait_low();
  (void)clock_high(t);
  scl_low(t);
  port_.set_reset(t.sda_active, 0);
}

template <class Port, class Waits>
hw::I2cResult BasicParallelI2c<Port, Waits>::finish(Txn& t) {
  stop(t);
  t.result.ok = t.active;
  return t.result;
}

template <class Port, class Waits>
hw::I2cResult BasicParallelI2c<Port, Waits>::write(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* data, std::size_t n) {
  Txn t = begin(buses);
  if (t.active == 0) return t.result;
  start(t);
  write_byte(t, static_cast<std::uint8_t>(static_cast<unsigned>(addr7) << 1u));
  for (std::size_t i = 0; i < n && t.active != 0; ++i) write_byte(t, data[i]);
  return finish(t);
}

template <class Port, class Waits>
hw::I2cResult BasicParallelI2c<Port, Waits>::write_read(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* tx, std::size_t ntx,
                                      std::uint8_t* rx, std::size_t nrx) {
  Txn t = begin(buses);
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b)
    if ((buses & i2c_detail::bit(b)) != 0)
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
