// ADC1 on the STM32F405, single software-started conversions (480-cycle sampling), and what the
// board measures with it: the internal temperature sensor (channel 16: typical V25 = 0.76 V and
// 2.5 mV/degC, so +-1.5 degC absolute but fine for drift alerts) and the supply voltage through a
// resistive divider.
#pragma once

#include <cstdint>

#include "hw/thermometer.hpp"
#include "hw/voltage_sensor.hpp"

namespace magtrack::fw::stm32 {

class Adc1 {
 public:
  Adc1();  // clocks, temperature sensor on, ADC on
  // One conversion of `channel` (0..18): 12-bit result, false on timeout.
  bool convert(unsigned channel, std::uint32_t& raw);
};

class AdcThermometer final : public hw::Thermometer {
 public:
  explicit AdcThermometer(Adc1& adc) : adc_(adc) {}
  bool read_decicelsius(std::int32_t& t) override;

 private:
  Adc1& adc_;
};

class AdcVoltage final : public hw::VoltageSensor {
 public:
  // Reads channel through a divider: V = V_adc * (r_top + r_bottom) / r_bottom.
  AdcVoltage(Adc1& adc, unsigned channel, std::uint32_t r_top, std::uint32_t r_bottom)
      : adc_(adc), channel_(channel), r_top_(r_top), r_bottom_(r_bottom) {}
  bool read_millivolts(std::uint32_t& mv) override;

 private:
  Adc1& adc_;
  unsigned channel_;
  std::uint32_t r_top_, r_bottom_;
};

}  // namespace magtrack::fw::stm32
