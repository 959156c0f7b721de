// The temperature task (paper Section 8, every 100 ms): converts on its own schedule and serves the
// latest value to everyone else without blocking them on the sensor.
#pragma once

#include <cstdint>

#include "app/scheduler.hpp"
#include "hw/thermometer.hpp"

namespace magtrack::fw::app {

class TemperatureTask final : public Task, public hw::Thermometer {
 public:
  explicit TemperatureTask(hw::Thermometer& source) : source_(source) {}
  void run(std::uint32_t) override { valid_ = source_.read_decicelsius(latest_); }
  bool read_decicelsius(std::int32_t& t) override {
    if (valid_) t = latest_;
    return valid_;
  }

 private:
  hw::Thermometer& source_;
  std::int32_t latest_ = 0;
  bool valid_ = false;
};

}  // namespace magtrack::fw::app
