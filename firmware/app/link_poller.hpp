// Moves bytes between the board's links and their buffers (USB and UART polling on the real board).
// The main loop polls it between tasks, the console task before and after handling commands, and
// long console work (dump, image) between its EEPROM reads, so that no command holds USB up.
#pragma once

namespace magtrack::fw::app {

class LinkPoller {
 public:
  virtual ~LinkPoller() = default;
  virtual void poll() = 0;

 protected:
  LinkPoller() = default;
  LinkPoller(const LinkPoller&) = default;
  LinkPoller& operator=(const LinkPoller&) = default;
};

}  // namespace magtrack::fw::app
