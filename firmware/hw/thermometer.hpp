// A temperature sensor (paper Section 3: the user is told the current temperature to compare with
// the calibration's). Target: the STM32's internal sensor on ADC1 channel 16.
#pragma once

#include <cstdint>

namespace magtrack::fw::hw {

class Thermometer {
 public:
  virtual ~Thermometer() = default;
  // Temperature in 0.1 degC; false when no conversion could be made.
  virtual bool read_decicelsius(std::int32_t& t) = 0;

 protected:
  Thermometer() = default;
  Thermometer(const Thermometer&) = default;
  Thermometer& operator=(const Thermometer&) = default;
};

}  // namespace magtrack::fw::hw
