// The main loop every STM32F405 image runs once its application is assembled (board/stm32f405/main.cpp,
// the real board; board/qemu_netduinoplus2/main.cpp, the simulated sensors under QEMU).
#pragma once

#include "app/application.hpp"
#include "hw/clock.hpp"

namespace magtrack::fw::stm32 {

// Runs the tasks that are due, forever: the watchdog is started and fed only while no task is later
// than its deadline, a broken stack canary records a stack fault and resets, and the links are polled
// between tasks.
[[noreturn]] void run_application(app::Application& application, hw::Clock& clock, app::LinkPoller& links);

}  // namespace magtrack::fw::stm32
