// Must NOT compile with only the app layer's usage requirements: the simulated hardware is the host's.
#include "sim/models/fake_clock.hpp"

int magtrack_fw_layer_probe_app_sim() { return 0; }
