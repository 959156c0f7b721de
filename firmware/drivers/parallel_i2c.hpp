// Bit-banged I2C master on up to 8 buses of one GPIO port, all clocked at once (paper Section 7).
//
// Every bus has its own SDA pin; SCL pins may be shared (one pin for all) or per bus. Each bit is one
// BSRR write for all SDA lines, SCL toggled for all buses together, and one IDR read samples every
// bus, so 8 sensors are written and read in the time one would take. Acknowledge is tracked per bus:
// a bus whose device NAKs is dropped from the rest of the transaction (its SDA is released, it still
// gets a STOP) and reported in I2cResult::nacked. Clock stretching waits at most
// `stretch_timeout_polls` polls, then the bus is reported in I2cResult::timeout; nothing can hang.
// Pins must be configured open-drain with pull-ups (the board does that) and be idle high.
//
// The engine is a template over its port and its waits: the host instantiates it on the interfaces
// (ParallelI2c: hw::GpioPort + hw::BitDelay, any simulated backend), the board on its final classes
// so that the BSRR/IDR accesses and the cycle-counter waits are inlined into the bit loop (the same
// source either way; definitions in parallel_i2c_impl.hpp).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

#include "hw/clock.hpp"
#include "hw/gpio_port.hpp"
#include "hw/i2c_buses.hpp"

namespace magtrack::fw::drivers {

// The waits for fast-mode timing (I2C spec: SCL low and bus free >= 1.3 us, SCL high and START/STOP
// setup/hold >= 0.6 us). The high wait is longer than the minimum so that, with the fewest cycles the
// bit loop can take (its instruction count), the clock period stays >= 2.5 us (<= 400 kHz); see
// firmware/README.md "Bus timing" and tests/i2c_timing_test.cpp.
inline constexpr std::uint32_t kFastModeLowNs = 1300;
inline constexpr std::uint32_t kFastModeHighNs = 1000;

struct ParallelI2cConfig {
  std::array<hw::PinMask, hw::kMaxBuses> sda{};  // one pin per bus; 0 = bus not wired
  std::array<hw::PinMask, hw::kMaxBuses> scl{};  // SCL pin of each bus (the same pin when shared)
  std::uint32_t stretch_timeout_polls = 2000;    // polls of SCL (one wait_low each)
};

// Port: read() / set_reset() as hw::GpioPort; Waits: wait_low() / wait_high() as hw::BitDelay.
template <class Port, class Waits>
class BasicParallelI2c final : public hw::I2cBuses {
 public:
  // bit_waits: the SCL low / high waits (fast mode: >= 1.3 us / >= 0.6 us).
  BasicParallelI2c(Port& port, Waits& bit_waits, const ParallelI2cConfig& config);

  hw::BusMask wired() const override { return wired_; }
  hw::I2cResult write(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* data, std::size_t n) override;
  hw::I2cResult write_read(hw::BusMask buses, std::uint8_t addr7, const std::uint8_t* tx, std::size_t ntx,
                           std::uint8_t* rx, std::size_t nrx) override;

  // Releases every line (idle state). Call once after the pins are configured.
  void release_all();

 private:
  struct Txn {
    hw::BusMask clocked = 0;  // buses whose SCL we toggle (involved, not timed out or stuck)
    hw::BusMask active = 0;   // buses whose SDA we drive and sample (clocked and not NAKed)
    // Their pins, kept with the masks so that a bit costs no per-bus loop (see update_pins).
    hw::PinMask scl_pins = 0;    // SCL of the clocked buses
    hw::PinMask sda_clocked = 0; // SDA of the clocked buses
    hw::PinMask sda_active = 0;  // SDA of the active buses
    hw::I2cResult result{};
  };

  hw::PinMask sda_of(hw::BusMask buses) const;
  hw::PinMask scl_of(hw::BusMask buses) const;
  Txn begin(hw::BusMask buses) const;
  void update_pins(Txn& t) const;
  void unclock(Txn& t, hw::BusMask buses, hw::BusMask& reason);
  hw::BusMask sda_reads(const Txn& t, hw::PinMask levels, bool level) const;
  void scl_release(Txn& t);
  hw::PinMask clock_high(Txn& t);
  void scl_low(const Txn& t);
  void drop(Txn& t, hw::BusMask buses, hw::BusMask& reason);
  void start(Txn& t);
  void repeated_start(Txn& t);
  void stop(Txn& t);
  void write_byte(Txn& t, std::uint8_t byte);
  void read_byte(Txn& t, std::uint8_t* rx, std::size_t nrx, std::size_t index, bool ack);
  hw::I2cResult finish(Txn& t);

  Port& port_;
  Waits& delay_;
  const ParallelI2cConfig& config_;
  hw::BusMask wired_ = 0;
  bool sda_is_bus_pin_ = true;  // bus b's SDA is pin b (the board's layout): bytes by transpose
};

// The engine on the interfaces: host tests and simulated boards.
using ParallelI2c = BasicParallelI2c<hw::GpioPort, hw::BitDelay>;
extern template class BasicParallelI2c<hw::GpioPort, hw::BitDelay>;

}  // namespace magtrack::fw::drivers
