// Compiles with only the app layer's usage requirements: what app code may include.
#include "app/console.hpp"
#include "drivers/ist8308.hpp"
#include "hw/clock.hpp"

int magtrack_fw_layer_probe_ok() { return 0; }
