#include "board/stm32f405/adc.hpp"

#include "board/stm32f405/registers.hpp"

namespace magtrack::fw::stm32 {
namespace {
constexpr std::uint32_t kVrefMv = 3300;
}

Adc1::Adc1() {
  reg<rcc::kApb2enr>() |= (1u << 8);  // ADC1EN
  reg<adc1::kCcr>() = (reg<adc1::kCcr>() & ~(0x3u << 16)) | (0x1u << 16) | (1u << 23);  // PCLK2/4, TSVREFE
  reg<adc1::kSmpr1>() = 0x07FFFFFFu;  // channels 10..18: 480 cycles (the sensor needs >= 10 us)
  reg<adc1::kSqr1>() = 0;             // one conversion per start
  reg<adc1::kCr2>() = 1u;             // ADON
}

bool Adc1::convert(unsigned channel, std::uint32_t& raw) {
  if (channel > 18) return false;
  if (channel < 10) reg<adc1::kSmpr1 + 4>() |= (0x7u << (3 * channel));  // SMPR2: 480 cycles
  reg<adc1::kSqr3>() = channel;
  reg<adc1::kCr2>() |= (1u << 30);  // SWSTART
  for (std::uint32_t i = 0; i < 20000; ++i) {
    if ((reg<adc1::kSr>() & (1u << 1)) == 0) continue;
    raw = reg<adc1::kDr>() & 0xFFFu;
    return true;
  }
  return false;
}

bool AdcThermometer::read_decicelsius(std::int32_t& t) {
  std::uint32_t raw = 0;
  if (!adc_.convert(16, raw)) return false;
  const auto mv = static_cast<std::int32_t>(raw * kVrefMv / 4095);
  t = (mv - 760) * 4 + 250;  // (V - 0.76 V) / 2.5 mV per degC + 25 degC, in 0.1 degC
  return true;
}

bool AdcVoltage::read_millivolts(std::uint32_t& mv) {
  std::uint32_t raw = 0;
  if (!adc_.convert(channel_, raw)) return false;
  mv = raw * kVrefMv / 4095 * (r_top_ + r_bottom_) / r_bottom_;
  return true;
}

}  // namespace magtrack::fw::stm32
