// Must NOT compile with what a source of magtrack::core sees: core cannot reach the I/O library's headers.
#include "magtrack/session.hpp"

int magtrack_layer_probe_core_includes_io() { return 0; }
