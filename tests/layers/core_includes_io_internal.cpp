// Must NOT compile with what a source of magtrack::core sees: nor the I/O library's internal headers.
#include "recording/recording_format.hpp"

int magtrack_layer_probe_core_includes_io_internal() { return 0; }
