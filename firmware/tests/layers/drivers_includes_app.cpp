// Must NOT compile with only the drivers layer's usage requirements: drivers cannot reach app/.
#include "app/scheduler.hpp"

int magtrack_fw_layer_probe_drivers_app() { return 0; }
