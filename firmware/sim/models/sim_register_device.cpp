#include "sim/models/sim_register_device.hpp"

namespace magtrack::fw::sim {

bool SimRegisterDevice::on_write_byte(std::uint8_t byte) {
  if (nak_data_) return false;
  if (!pointer_set_) {
    pointer_ = byte;
    pointer_set_ = true;
    return true;
  }
  ++register_writes_;
  write_reg(pointer_++, byte);
  return true;
}

}  // namespace magtrack::fw::sim
