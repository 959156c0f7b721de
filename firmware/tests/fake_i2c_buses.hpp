// A transaction-level hw::I2cBuses for driver tests, beside the bit-level simulation (sim/: the real
// parallel engine clocking simulated devices on an open-drain port). Each bus holds one register-file
// device (an address, 256 registers, a register pointer that auto-increments, as the IST8308 and the
// usual sensors do); a write sets the pointer from its first byte and stores the rest, a read starts
// at the pointer. Faults are injected per bus for a number of transactions (NACK, clock-stretch
// timeout, SDA stuck), every transaction is logged, and hooks let a test model what a register does
// (a self-clearing bit, data ready after a trigger) without a device model at the bit level.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <vector>

#include "hw/i2c_buses.hpp"

namespace magtrack::fw::testing {

class FakeI2cBuses final : public hw::I2cBuses {
 public:
  struct Device {
    bool present = false;
    std::uint8_t address = 0;
    std::array<std::uint8_t, 256> regs{};
    std::uint8_t pointer = 0;
  };
  enum class Fault { kNack, kTimeout, kStuck };
  struct Transaction {
    bool read = false;  // write_read (else write)
    hw::BusMask buses = 0;
    std::uint8_t address = 0;
    std::vector<std::uint8_t> tx;
    std::size_t nrx = 0;
    hw::I2cResult result;
  };

  explicit FakeI2cBuses(hw::BusMask wired = 0xFF) : wired_(wired) {}

  // Puts a device at `address` on bus b (registers zero).
  Device& attach(std::size_t b, std::uint8_t address) {
    devices_[b] = Device{};
    devices_[b].present = true;
    devices_[b].address = address;
    return devices_[b];
  }
  Device& device(std::size_t b) { return devices_[b]; }
  // The next `transactions` transactions that involve bus b fail with `fault` (-1: all of them).
  void fail(std::size_t b, Fault fault, int transactions = -1) { faults_[b] = {fault, transactions}; }
  void heal(std::size_t b) { faults_[b].remaining = 0; }

  // Called after a register is written, and for every register byte read (it may change the value the
  // host gets, and the register).
  std::function<void(std::size_t bus, std::uint8_t reg, std::uint8_t value)> on_write;
  std::function<void(std::size_t bus, std::uint8_t reg, std::uint8_t& value)> on_read;
  std::vector<Transaction> log;

  hw::BusMask wired() const override { return wired_; }

  hw::I2cResult write(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* data, std::size_t n) override {
    hw::I2cResult r;
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
      if (!take_part(buses, b, addr7, r)) continue;
      store(b, data, n);
      mark(r.ok, b);
    }
    log.push_back({false, buses, addr7, {data, data + n}, 0, r});
    return r;
  }

  hw::I2cResult write_read(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* tx, std::size_t ntx,
                           std::uint8_t* rx, std::size_t nrx) override {
    hw::I2cResult r;
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
      if ((buses & bit(b)) == 0) continue;
      std::uint8_t* row = rx + b * nrx;
      if (!take_part(buses, b, addr7, r)) {
        for (std::size_t i = 0; i < nrx; ++i) row[i] = 0;  // a failed row is zeroed (hw/i2c_buses.hpp)
        continue;
      }
      store(b, tx, ntx);
      Device& d = devices_[b];
      for (std::size_t i = 0; i < nrx; ++i) {
        const std::uint8_t reg = d.pointer++;
        std::uint8_t value = d.regs[reg];
        if (on_read) on_read(b, reg, value);
        row[i] = value;
      }
      mark(r.ok, b);
    }
    log.push_back({true, buses, addr7, {tx, tx + ntx}, nrx, r});
    return r;
  }

  // Transactions in the log that involved bus b and read (or wrote) register `reg` first.
  std::size_t count(std::size_t b, bool read, std::uint8_t reg) const {
    std::size_t n = 0;
    for (const Transaction& t : log)
      n += (t.read == read && (t.buses & bit(b)) != 0 && !t.tx.empty() && t.tx[0] == reg) ? 1u : 0u;
    return n;
  }

 private:
  struct Injected {
    Fault fault = Fault::kNack;
    int remaining = 0;
  };
  static constexpr hw::BusMask bit(std::size_t b) { return static_cast<hw::BusMask>(1u << b); }
  static void mark(hw::BusMask& m, std::size_t b) { m = static_cast<hw::BusMask>(m | bit(b)); }

  // Whether bus b is in this transaction and answers; a fault or a missing device is recorded in r.
  bool take_part(hw::BusMask buses, std::size_t b, std::uint8_t addr7, hw::I2cResult& r) {
    if ((buses & wired_ & bit(b)) == 0) return false;
    Injected& f = faults_[b];
    if (f.remaining != 0) {
      if (f.remaining > 0) --f.remaining;
      mark(f.fault == Fault::kNack ? r.nacked : f.fault == Fault::kTimeout ? r.timeout : r.stuck, b);
      return false;
    }
    const Device& d = devices_[b];
    if (!d.present || d.address != addr7) {
      mark(r.nacked, b);
      return false;
    }
    return true;
  }

  void store(std::size_t b, const std::uint8_t* data, std::size_t n) {
    if (n == 0) return;
    Device& d = devices_[b];
    d.pointer = data[0];
    for (std::size_t i = 1; i < n; ++i) {
      const std::uint8_t reg = d.pointer++;
      d.regs[reg] = data[i];
      if (on_write) on_write(b, reg, data[i]);
    }
  }

  hw::BusMask wired_;
  std::array<Device, hw::kMaxBuses> devices_{};
  std::array<Injected, hw::kMaxBuses> faults_{};
};

}  // namespace magtrack::fw::testing
