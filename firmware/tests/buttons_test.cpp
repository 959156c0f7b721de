// Button debouncing on a scripted GPIO port.
#include "app/buttons.hpp"

#include <gtest/gtest.h>

namespace magtrack::fw {
namespace {

class ScriptedPort final : public hw::GpioPort {
 public:
  hw::PinMask read() override { return level; }
  void set_reset(hw::PinMask, hw::PinMask) override {}
  hw::PinMask level = 0xFFFF;  // pulled up: released
};

TEST(Buttons, PressNeedsConsecutiveAgreeingSamples) {
  ScriptedPort port;
  app::Buttons b(port, 0x0003, /*active_low=*/true, 4);
  b.sample();           // released at start
  port.level = 0xFFFE;  // button 0 down
  for (int i = 0; i < 3; ++i) b.sample();
  EXPECT_EQ(b.pressed(), 0);
  b.sample();
  EXPECT_EQ(b.pressed(), 0x0001);
  EXPECT_EQ(b.take_presses(), 0x0001);
  EXPECT_EQ(b.take_presses(), 0) << "latched once";
}

TEST(Buttons, BounceIsIgnored) {
  ScriptedPort port;
  app::Buttons b(port, 0x0003, true, 4);
  b.sample();  // released at start
  for (int i = 0; i < 20; ++i) {
    port.level = (i % 2 == 0) ? 0xFFFD : 0xFFFF;  // button 1 chattering
    b.sample();
  }
  EXPECT_EQ(b.pressed(), 0);
  EXPECT_EQ(b.take_presses(), 0);
}

TEST(Buttons, ReleaseIsDebouncedTooAndOtherPinsIgnored) {
  ScriptedPort port;
  app::Buttons b(port, 0x0001, true, 2);
  b.sample();
  port.level = 0x0000;  // everything low, only pin 0 watched
  b.sample();
  b.sample();
  EXPECT_EQ(b.pressed(), 0x0001);
  port.level = 0xFFFF;
  b.sample();
  EXPECT_EQ(b.pressed(), 0x0001);
  b.sample();
  EXPECT_EQ(b.pressed(), 0);
}

// P0 held at power-up is the calibration request (paper Section 6), not a press: a press latched from
// it would end the boot-time recording at once. It counts only once released and pressed again.
TEST(Buttons, AButtonHeldAtPowerUpIsNoPress) {
  ScriptedPort port;
  port.level = 0xFFFE;  // P0 held while the board starts
  app::Buttons b(port, 0x0003, true, 4);
  for (int i = 0; i < 50; ++i) b.sample();
  EXPECT_EQ(b.pressed(), 0x0001) << "it is down";
  EXPECT_EQ(b.take_presses(), 0) << "but it was never pressed";
  port.level = 0xFFFF;  // released
  for (int i = 0; i < 4; ++i) b.sample();
  EXPECT_EQ(b.pressed(), 0);
  EXPECT_EQ(b.take_presses(), 0);
  port.level = 0xFFFE;  // pressed again: that is a press
  for (int i = 0; i < 4; ++i) b.sample();
  EXPECT_EQ(b.take_presses(), 0x0001);
}

}  // namespace
}  // namespace magtrack::fw
