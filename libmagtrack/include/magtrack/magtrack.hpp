// libmagtrack, the whole public API in one include. Units: SI at the API (metres, tesla, A m^2, seconds,
// degC); every name in another unit says so with a suffix (_mm, _ut, _us, _hz, _deg). docs/architecture.md
// shows which header holds what.
#pragma once

#include "magtrack/cal_image.hpp"         // EEPROM calibration image (shared with the firmware)
#include "magtrack/calibration.hpp"       // Eqs. 1-4: ellipsoid and alignment fits, quality, temperature
#include "magtrack/calibration_file.hpp"  // EEPROM image / CSV in, JSON calibration file in and out
#include "magtrack/chunk_ring.hpp"        // the USB reader's lock-free ring
#include "magtrack/device_client.hpp"     // the device's console commands, its stream
#include "magtrack/dfu.hpp"               // firmware images and the USB DFU (DfuSe) update client
#include "magtrack/dipole_fit.hpp"        // the dipole fits, covariance, Cramer-Rao bound
#include "magtrack/dipole_model.hpp"      // Eq. 5 and its Jacobian
#include "magtrack/error.hpp"             // magtrack::Error
#include "magtrack/field_frame.hpp"       // calibrated field of one frame
#include "magtrack/file_transport.hpp"    // raw byte files, stdin, recordings as transports
#include "magtrack/frame_decoder.hpp"     // wire bytes -> RawFrame
#include "magtrack/geometry.hpp"          // the sensor array and its JSON file
#include "magtrack/magnet_model.hpp"      // finite magnets: sphere, cylinder (closed form)
#include "magtrack/motion_filter.hpp"     // Kalman filter and fixed-lag smoother on the pose
#include "magtrack/pose_output.hpp"       // poses as CSV / JSON Lines rows
#include "magtrack/pose_publisher.hpp"    // the latest pose for a reader on another thread (live view)
#include "magtrack/precision.hpp"         // Cramer-Rao precision map of an array
#include "magtrack/raw_frame.hpp"         // one decoded frame of raw counts
#include "magtrack/recording.hpp"         // recordings: writer, reader
#include "magtrack/session.hpp"           // the pipeline from a source to poses
#include "magtrack/sim.hpp"               // the synthetic sensor model
#include "magtrack/sim_device.hpp"        // the simulated device: scenes, wire, exact calibration
#include "magtrack/source.hpp"            // opening sources, choosing array and calibration
#include "magtrack/tracker.hpp"           // warm start, cold start, loss of track
#include "magtrack/multi_tracker.hpp"     // several magnets, identities, a changing count
#include "magtrack/transport.hpp"         // the byte-stream interface
#include "magtrack/transports.hpp"        // open_transport(spec): USB, tty, TCP, exec, sim
#include "magtrack/types.hpp"             // the enums several headers share
#include "magtrack/version.hpp"
#include "magtrack/wire.hpp"              // the frame codec (shared with the firmware)
