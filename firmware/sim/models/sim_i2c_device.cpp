#include "sim/models/sim_i2c_device.hpp"

namespace magtrack::fw::sim {

void SimI2cDevice::on_poll() {
  if (stretch_left_ > 0) --stretch_left_;
}

void SimI2cDevice::on_lines(bool scl, bool sda) {
  const bool prev_scl = prev_scl_;
  const bool prev_sda = prev_sda_;
  prev_scl_ = scl;
  prev_sda_ = sda;
  if (scl && prev_scl && sda != prev_sda) {
    if (!sda) {  // START (or repeated START)
      ++starts_;
      state_ = State::kAddr;
      bits_ = 0;
      shift_ = 0;
      drive(false);
      on_start();
    } else {  // STOP
      ++stops_;
      state_ = State::kIdle;
      drive(false);
      on_stop();
    }
    return;
  }
  if (scl && !prev_scl) on_rising(sda);
  if (!scl && prev_scl) on_falling();
}

void SimI2cDevice::on_rising(bool sda) {
  switch (state_) {
    case State::kAddr:
    case State::kRx:
      shift_ = static_cast<std::uint8_t>((static_cast<unsigned>(shift_) << 1u) | (sda ? 1u : 0u));
      ++bits_;
      break;
    case State::kTxAck:
      master_acked_ = !sda;
      break;
    default:
      break;
  }
}

void SimI2cDevice::load_tx() {
  shift_ = on_read_byte();
  bits_ = 0;
  drive((shift_ & 0x80u) == 0);
  state_ = State::kTx;
}

void SimI2cDevice::on_falling() {
  switch (state_) {
    case State::kAddr:
      if (bits_ < 8) break;
      reading_ = (shift_ & 1u) != 0;
      if (matches(static_cast<std::uint8_t>(shift_ >> 1)) && on_address(static_cast<std::uint8_t>(shift_ >> 1), reading_)) {
        drive(true);
        state_ = State::kAddrAck;
      } else {
        state_ = State::kIdle;
      }
      break;
    case State::kAddrAck:
      drive(false);
      begin_stretch();
      if (reading_) {
        load_tx();
      } else {
        state_ = State::kRx;
        bits_ = 0;
        shift_ = 0;
      }
      break;
    case State::kRx:
      if (bits_ < 8) break;
      if (on_write_byte(shift_)) {
        drive(true);
        state_ = State::kRxAck;
      } else {
        state_ = State::kIdle;
      }
      break;
    case State::kRxAck:
      drive(false);
      begin_stretch();
      state_ = State::kRx;
      bits_ = 0;
      shift_ = 0;
      break;
    case State::kTx:
      ++bits_;
      if (bits_ < 8) {
        drive(((static_cast<unsigned>(shift_) << bits_) & 0x80u) == 0);
      } else {
        drive(false);
        state_ = State::kTxAck;
      }
      break;
    case State::kTxAck:
      if (master_acked_) load_tx();
      else state_ = State::kIdle;
      break;
    case State::kIdle:
      break;
  }
}

}  // namespace magtrack::fw::sim
