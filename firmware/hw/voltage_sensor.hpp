// A voltage measurement (paper Section 8: the ADC measures the supply voltage).
#pragma once

#include <cstdint>

namespace magtrack::fw::hw {

class VoltageSensor {
 public:
  virtual ~VoltageSensor() = default;
  // Millivolts; false when no conversion could be made.
  virtual bool read_millivolts(std::uint32_t& mv) = 0;

 protected:
  VoltageSensor() = default;
  VoltageSensor(const VoltageSensor&) = default;
  VoltageSensor& operator=(const VoltageSensor&) = default;
};

}  // namespace magtrack::fw::hw
