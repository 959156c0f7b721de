// The host stand-in for the sensor side of the board: one simulated GPIO port with 8 SDA lines
// (pins 0..7) and a shared SCL (pin 8), the real parallel I2C engine on it, and a simulated IST8308
// on each bus that the test populates.
#pragma once

#include <array>
#include <memory>

#include "drivers/parallel_i2c.hpp"
#include "sim/models/fake_clock.hpp"
#include "sim/models/sim_gpio_port.hpp"
#include "sim/models/sim_ist8308.hpp"

namespace magtrack::fw::sim {

class SimSensorBoard {
 public:
  static constexpr unsigned kSclPin = 8;
  static constexpr std::uint32_t kSensorResetMs = 3;  // soft reset time of the timed sensors

  static drivers::ParallelI2cConfig bus_config() {
    drivers::ParallelI2cConfig c;
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
      c.sda[b] = static_cast<hw::PinMask>(1u << b);
      c.scl[b] = static_cast<hw::PinMask>(1u << kSclPin);
    }
    c.stretch_timeout_polls = 100;
    return c;
  }

  SimSensorBoard() = default;
  SimSensorBoard(const SimSensorBoard&) = delete;
  SimSensorBoard& operator=(const SimSensorBoard&) = delete;

  // Puts a simulated IST8308 on each bus in `buses`.
  void populate(hw::BusMask buses) {
    for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
      if ((buses & (1u << b)) == 0 || sensors[b]) continue;
      sensors[b] = std::make_unique<SimIst8308>();
      if (timed_conversions) {
        sensors[b]->set_clock(&clock);
        sensors[b]->set_reset_ms(kSensorResetMs);
      }
      port.attach(*sensors[b], kSclPin, static_cast<unsigned>(b));
    }
  }

  bool timed_conversions = true;  // sensors take their real conversion time (set before populate)
  SimGpioPort port;
  NoDelay delay;
  FakeClock clock{0};
  std::array<std::unique_ptr<SimIst8308>, hw::kMaxBuses> sensors;

 private:
  const drivers::ParallelI2cConfig config_ = bus_config();

 public:
  drivers::ParallelI2c i2c{port, delay, config_};
};

}  // namespace magtrack::fw::sim
