// Must NOT compile with only the app layer's usage requirements: app uses the sensors through
// hw::MagnetometerArray and names no sensor part (nor any other driver).
#include "drivers/ist8308.hpp"

int magtrack_fw_layer_probe_app_ist8308() { return 0; }
