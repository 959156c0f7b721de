// Must NOT compile with what a source of the I/O library sees: it uses core's public headers only.
#include "base/json_parse.hpp"

int magtrack_layer_probe_io_includes_core_internal() { return 0; }
