// Compiles with exactly what a source of magtrack::core sees (its public and internal headers): every
// public header of core is there, and one internal header by its subsystem. Part of the build.
#include "magtrack/core.hpp"

#include "base/json_parse.hpp"

int magtrack_layer_probe_core_sees_core() { return 0; }
