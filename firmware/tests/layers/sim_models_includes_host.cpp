// Must NOT compile with only the device models' usage requirements: sim/models go into the QEMU image
// (no heap, no OS), so they cannot reach the host-only sim/host.
#include "sim/host/host_board.hpp"

int magtrack_fw_layer_probe_sim_models_host() { return 0; }
