// Compiles with what a source of the I/O library sees: the whole public API (core's headers and its own).
#include "magtrack/magtrack.hpp"

#include "recording/recording_format.hpp"

int magtrack_layer_probe_io_sees_everything_public() { return 0; }
