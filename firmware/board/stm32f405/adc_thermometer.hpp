// hw::Thermometer on the STM32F405's internal temperature sensor (ADC1 channel 16): typical
// V25 = 0.76 V and 2.5 mV/degC (datasheet), so +-1.5 degC absolute but fine for drift alerts.
#pragma once

#include "hw/thermometer.hpp"

namespace magtrack::fw::stm32 {

class AdcThermometer final : public hw::Thermometer {
 public:
  AdcThermometer();
  bool read_decicelsius(std::int32_t& t) override;
};

}  // namespace magtrack::fw::stm32
