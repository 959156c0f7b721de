// Must NOT compile with only the app layer's usage requirements: app code cannot reach the board.
#include "board/stm32f405/registers.hpp"

int magtrack_fw_layer_probe_app_board() { return 0; }
