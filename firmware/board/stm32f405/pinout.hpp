// Pin-out of the magtrack board (STM32F405RG, LQFP64). Documented in firmware/README.md.
#pragma once

#include <cstdint>

#include "board/stm32f405/registers.hpp"
#include "drivers/parallel_i2c.hpp"

namespace magtrack::fw::board {

// Bit-banged I2C waits: fast-mode timing (drivers/parallel_i2c.hpp, firmware/README.md "Bus timing").
inline constexpr std::uint32_t kI2cLowNs = drivers::kFastModeLowNs;
inline constexpr std::uint32_t kI2cHighNs = drivers::kFastModeHighNs;

// Sensor buses: PC0..PC7 = SDA of sensors 0..7, PC8 = shared SCL (all on GPIOC, so one BSRR write
// drives every bus and one IDR read samples every bus).
inline constexpr std::uintptr_t kSensorPort = stm32::gpio::kPortC;
inline constexpr std::uint16_t kSensorSdaPins = 0x00FF;
inline constexpr std::uint16_t kSensorSclPin = 1u << 8;

inline drivers::ParallelI2cConfig sensor_bus_config() {
  drivers::ParallelI2cConfig c;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    c.sda[b] = static_cast<hw::PinMask>(1u << b);
    c.scl[b] = kSensorSclPin;
  }
  c.stretch_timeout_polls = 800;  // ~1 ms at 400 kHz half periods
  return c;
}

// EEPROM (24M01) on its own bit-banged bus: PB10 = SCL, PB11 = SDA.
inline constexpr std::uintptr_t kEepromPort = stm32::gpio::kPortB;
inline constexpr std::uint16_t kEepromSclPin = 1u << 10;
inline constexpr std::uint16_t kEepromSdaPin = 1u << 11;

inline drivers::ParallelI2cConfig eeprom_bus_config() {
  drivers::ParallelI2cConfig c;
  c.sda[0] = kEepromSdaPin;
  c.scl[0] = kEepromSclPin;
  c.stretch_timeout_polls = 800;
  return c;
}

// Console USART1: PB6 = TX, PB7 = RX (AF7).
inline constexpr std::uint16_t kUsartPins = (1u << 6) | (1u << 7);
inline constexpr std::uint32_t kUsartAf = 7;

// GPIOA: PA0 = button P0 (calibration, active low), PA1 = power button (active low),
// PA4 = battery hold MOSFET (high = keep battery connected), PA5 = status LED (high = on),
// PA9 = USB VBUS sense, PA11/PA12 = USB OTG FS DM/DP (reserved for the USB class).
inline constexpr std::uintptr_t kControlPort = stm32::gpio::kPortA;
inline constexpr std::uint16_t kButtonP0 = 1u << 0;
inline constexpr std::uint16_t kButtonPower = 1u << 1;
inline constexpr std::uint16_t kBatteryHold = 1u << 4;
inline constexpr std::uint16_t kLed = 1u << 5;
inline constexpr std::uint16_t kVbusSense = 1u << 9;
// PA6 = ADC1 channel 6: supply (battery or USB 5 V after the diode) through 100 k / 47 k.
inline constexpr std::uint16_t kSupplySense = 1u << 6;
inline constexpr unsigned kSupplyAdcChannel = 6;
inline constexpr std::uint32_t kSupplyDividerTop = 100'000, kSupplyDividerBottom = 47'000;

}  // namespace magtrack::fw::board
