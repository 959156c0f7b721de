// Must NOT compile with only the util layer's usage requirements: util sits below the drivers.
#include "drivers/ist8308.hpp"

int magtrack_fw_layer_probe_util_drivers() { return 0; }
