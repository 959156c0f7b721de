// Compiles with only the app layer's usage requirements: what app code may include.
#include "app/console.hpp"
#include "hw/clock.hpp"
#include "hw/magnetometer_array.hpp"
#include "util/ring_buffer.hpp"

int magtrack_fw_layer_probe_ok() { return 0; }
