#include "app/buttons.hpp"

namespace magtrack::fw::app {

void Buttons::sample() {
  const hw::PinMask raw = port_.read();
  const auto down = static_cast<hw::PinMask>((active_low_ ? static_cast<hw::PinMask>(~raw) : raw) & pins_);
  if (!started_) {
    started_ = true;
    stable_ = down;
    return;
  }
  for (unsigned p = 0; p < 16; ++p) {
    const auto bit = static_cast<hw::PinMask>(1u << p);
    if ((pins_ & bit) == 0) continue;
    if (((down ^ stable_) & bit) == 0) {
      count_[p] = 0;
      continue;
    }
    if (++count_[p] < samples_) continue;
    count_[p] = 0;
    stable_ = static_cast<hw::PinMask>(stable_ ^ bit);
    if ((stable_ & bit) != 0) presses_ = static_cast<hw::PinMask>(presses_ | bit);
  }
}

hw::PinMask Buttons::take_presses() {
  const hw::PinMask p = presses_;
  presses_ = 0;
  return p;
}

}  // namespace magtrack::fw::app
