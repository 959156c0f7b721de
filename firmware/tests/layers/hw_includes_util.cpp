// Must NOT compile with only the hw layer's usage requirements: the interfaces include nothing of the firmware.
#include "util/ring_buffer.hpp"

int magtrack_fw_layer_probe_hw_util() { return 0; }
