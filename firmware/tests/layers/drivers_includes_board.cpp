// Must NOT compile with only the drivers layer's usage requirements: drivers touch no register.
#include "board/stm32f405/registers.hpp"

int magtrack_fw_layer_probe_drivers_board() { return 0; }
