#include "sim/host/host_board.hpp"

#include <cmath>

namespace magtrack::fw::sim {

void RotatingFieldFeed::update(std::uint32_t now_ms, drivers::ist8308::Range, SimSensorBoard& board) {
  constexpr double kPi = 3.14159265358979323846;
  const double t = static_cast<double>(now_ms) / 1000.0;
  for (std::size_t b = 0; b < hw::kMaxBuses; ++b) {
    if (!board.sensors[b]) continue;
    const double a = 2.0 * kPi * t / 10.0 + static_cast<double>(b) * kPi / 4.0;
    board.sensors[b]->set_field_ut(5.0 * std::cos(a), 20.0 + 5.0 * std::sin(a), -42.0);
  }
}

double SimThermometer::celsius() const {
  return start_c_ + ramp_c_per_s_ * static_cast<double>(clock_.now_ms()) / 1000.0;
}

bool SimThermometer::read_decicelsius(std::int32_t& t) {
  if (!present_) return false;
  t = static_cast<std::int32_t>(std::lround(celsius() * 10.0));
  return true;
}

drivers::ParallelI2cConfig HostBoard::eeprom_bus_config() {
  drivers::ParallelI2cConfig c;
  c.sda[0] = 1u << 11;  // as on the board: PB11 SDA, PB10 SCL
  c.scl[0] = 1u << 10;
  return c;
}

HostBoard::HostBoard(hw::ByteTransport& io, hw::BusMask populated, SensorFeed& feed, const HostBoardOptions& options)
    : feed_(feed),
      sensors_(board_.i2c, board_.clock, sensor_config_),
      eeprom_chip_(0, 2),
      eeprom_bus_(eeprom_port_, board_.delay, eeprom_bus_cfg_),
      eeprom_(eeprom_bus_, board_.clock, eeprom_config_),
      recorder_(eeprom_),
      thermometer_(board_.clock),
      options_(options),
      app_(app::BoardParts{io, board_.clock, sensors_, control_, SimControlPort::kPins, "sim", &thermometer_,
                           &recorder_, &supply_, nullptr}) {
  eeprom_port_.attach(eeprom_chip_, 10, 11);
  if (options_.eeprom_image.size() == SimEeprom::kSize) eeprom_chip_.memory() = options_.eeprom_image;
  options_.eeprom_image.clear();
  board_.populate(populated);
  const hw::MagnetometerErrors init = sensors_.init(drivers::ist8308::Range::k500uT);  // the map says who answered
  if (options_.thermometer) thermometer_.set(options_.temperature_c, options_.temperature_ramp_c_per_s);
  control_.usb_power = options_.usb_power;
  control_.p0_down = options_.hold_p0;
  p0_held_from_power_up_ = options_.hold_p0;
  // As board/stm32f405/main.cpp: power-up, then the application. No banner: the simulated board is a
  // USB device whose port is not open yet at power-up, where the real board's banner is dropped too
  // (its UART shows it); hosts see a clean stream from their first command.
  app_.start(app::power_up(control_, SimControlPort::kPins), init.no_sensors, /*greet=*/false);
}

// The board lives every millisecond up to now_ms, as a real one would have while the host process
// was not scheduled: a hiccup of the host delays the output, it does not make the board skip sampling
// slots. More than a second behind (a stopped process), it jumps and the scheduler skips as on a stall.
void HostBoard::step(std::uint32_t now_ms) {
  // The board's time has no gaps: every millisecond up to now_ms runs in turn (a host that comes late,
  // a loaded machine, costs the board no slots), up to a second of catch-up; tasks' busy waits may have
  // moved the clock already.
  constexpr std::uint32_t kMaxCatchUpMs = 1000;
  auto behind = [&] { return static_cast<std::int32_t>(now_ms - board_.clock.now_ms()); };
  if (behind() > static_cast<std::int32_t>(kMaxCatchUpMs))
    board_.clock.advance_ms(static_cast<std::uint32_t>(behind()) - kMaxCatchUpMs);
  do {
    if (powered_off()) return;
    if (behind() > 0) board_.clock.advance_ms(1);
    if (p0_held_from_power_up_ && board_.clock.now_ms() >= options_.p0_release_ms) {
      control_.p0_down = false;  // the user lets go of the button held at power-up (once)
      p0_held_from_power_up_ = false;
    }
    if (thermometer_.present()) feed_.set_temperature_c(thermometer_.celsius());  // the sensors drift with it
    feed_.update(board_.clock.now_ms(), sensors_.range(), board_);
    app_.run_due(board_.clock.now_ms());
  } while (behind() > 0);
}

}  // namespace magtrack::fw::sim
