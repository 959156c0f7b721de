#include "board/stm32f405/adc_thermometer.hpp"

#include "board/stm32f405/registers.hpp"

namespace magtrack::fw::stm32 {

AdcThermometer::AdcThermometer() {
  reg<rcc::kApb2enr>() |= (1u << 8);                         // ADC1EN
  reg<adc1::kCcr>() = (reg<adc1::kCcr>() & ~(0x3u << 16)) | (0x1u << 16) | (1u << 23);  // PCLK2/4, TSVREFE
  reg<adc1::kSmpr1>() |= (0x7u << 18);                       // 480 cycles: the sensor needs >= 10 us
  reg<adc1::kSqr1>() = 0;                                    // one conversion
  reg<adc1::kSqr3>() = 16;                                   // channel 16
  reg<adc1::kCr2>() = 1u;                                    // ADON
}

bool AdcThermometer::read_decicelsius(std::int32_t& t) {
  reg<adc1::kCr2>() |= (1u << 30);  // SWSTART
  for (std::uint32_t i = 0; i < 20000; ++i) {
    if ((reg<adc1::kSr>() & (1u << 1)) == 0) continue;
    const auto raw = static_cast<std::int32_t>(reg<adc1::kDr>() & 0xFFFu);
    const std::int32_t mv = raw * 3300 / 4095;
    t = (mv - 760) * 4 + 250;  // (V - 0.76 V) / 2.5 mV per degC + 25 degC, in 0.1 degC
    return true;
  }
  return false;
}

}  // namespace magtrack::fw::stm32
