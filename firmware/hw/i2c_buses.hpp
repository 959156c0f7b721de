// I2C on up to 8 buses at once: every transaction addresses the same device address on a set of
// buses, all clocked together. Results are per bus, as bit masks, so one missing or failing device is
// reported and never blocks the others. A single bus is the case `buses == 0x01`.
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::fw::hw {

using BusMask = std::uint8_t;  // bit b = bus b
inline constexpr std::size_t kMaxBuses = 8;

struct I2cResult {
  BusMask ok = 0;       // every byte acknowledged (for reads: address acknowledged and data clocked in)
  BusMask nacked = 0;   // the device did not acknowledge the address or a written byte
  BusMask timeout = 0;  // SCL held low (clock stretching) longer than the bounded timeout
  BusMask stuck = 0;    // SDA held low before START and bus recovery failed
  constexpr BusMask failed() const { return static_cast<BusMask>(nacked | timeout | stuck); }
};

class I2cBuses {
 public:
  virtual ~I2cBuses() = default;

  // Buses that are wired on this board.
  virtual BusMask wired() const = 0;

  // START, address+W, the n bytes `data`, STOP on every bus in `buses` (the same bytes everywhere).
  virtual I2cResult write(BusMask buses, std::uint8_t addr7, const std::uint8_t* data, std::size_t n) = 0;

  // START, address+W, the ntx bytes `tx`, repeated START, address+R, nrx bytes, STOP.
  // ntx == 0 skips the write phase. Bytes of bus b land in rx[b * nrx + i], so rx must hold
  // (highest bus in `buses` + 1) * nrx bytes; rows of requested buses that fail are zeroed, other rows
  // are not touched.
  virtual I2cResult write_read(BusMask buses, std::uint8_t addr7, const std::uint8_t* tx, std::size_t ntx,
                               std::uint8_t* rx, std::size_t nrx) = 0;

 protected:
  I2cBuses() = default;
  I2cBuses(const I2cBuses&) = default;
  I2cBuses& operator=(const I2cBuses&) = default;
};

}  // namespace magtrack::fw::hw
