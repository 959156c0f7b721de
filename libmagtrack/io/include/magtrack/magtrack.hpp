// libmagtrack, the whole public API in one include: the core (magtrack/core.hpp, the maths) and the I/O
// library's headers. Units: SI at the API (metres, tesla, A m^2, seconds, degC); every name in another
// unit says so with a suffix (_mm, _ut, _us, _hz, _deg). docs/architecture.md shows which header holds what.
#pragma once

#include "magtrack/core.hpp"
// transport: byte streams from devices, files and programs
#include "magtrack/chunk_ring.hpp"        // the USB reader's lock-free ring
#include "magtrack/file_transport.hpp"    // raw byte files, stdin, recordings as transports
#include "magtrack/transport.hpp"         // the byte-stream interface
#include "magtrack/transports.hpp"        // open_transport(spec): USB, tty, TCP, exec, sim
// recording: the raw stream with its times, kept and replayed
#include "magtrack/recording.hpp"         // recordings: writer, reader, replay
// device: talking to the firmware
#include "magtrack/device_client.hpp"     // the device's console commands, its stream
#include "magtrack/dfu.hpp"               // firmware images and the USB DFU (DfuSe) update client
// pipeline: a source spec to poses
#include "magtrack/pose_output.hpp"       // poses as CSV / JSON Lines rows
#include "magtrack/pose_publisher.hpp"    // the latest pose for a reader on another thread (live view)
#include "magtrack/session.hpp"           // the pipeline from a source to poses
#include "magtrack/source.hpp"            // opening sources, choosing array and calibration
