// magtrack::core, the maths, in one include: every public header of the core library and nothing of
// the I/O one (magtrack/magtrack.hpp adds transports, recordings, the device and the Session). An app
// that only fits or calibrates includes this and links magtrack::core: no libusb, no threads.
// Units: SI at the API (metres, tesla, A m^2, seconds, degC); every name in another unit says so with a
// suffix (_mm, _ut, _us, _hz, _deg). docs/architecture.md shows which header holds what.
#pragma once

// base: errors, files, the sensor array
#include "magtrack/defaults.hpp"          // the noise and frame rate everything starts from
#include "magtrack/error.hpp"             // magtrack::Error
#include "magtrack/export.hpp"            // MAGTRACK_EXPORT
#include "magtrack/field_frame.hpp"       // calibrated field of one frame
#include "magtrack/files.hpp"             // reading and writing the user's files
#include "magtrack/geometry.hpp"          // the sensor array and its JSON file
#include "magtrack/types.hpp"             // the enums several headers share
#include "magtrack/version.hpp"
// wire: the device's formats (shared with the firmware)
#include "magtrack/cal_image.hpp"         // EEPROM calibration image
#include "magtrack/frame_decoder.hpp"     // wire bytes -> RawFrame
#include "magtrack/raw_frame.hpp"         // one decoded frame of raw counts
#include "magtrack/wire.hpp"              // the frame codec
// model: the field of a magnet
#include "magtrack/dipole_model.hpp"      // Eq. 5 and its Jacobian
#include "magtrack/magnet_model.hpp"      // finite magnets: sphere, cylinder (closed form)
// fit: one frame to a pose, and its precision
#include "magtrack/dipole_fit.hpp"        // the dipole fits, covariance, Cramer-Rao bound
#include "magtrack/precision.hpp"         // Cramer-Rao precision map of an array
// track: frames over time
#include "magtrack/motion_filter.hpp"     // Kalman filter and fixed-lag smoother on the pose
#include "magtrack/multi_tracker.hpp"     // several magnets, identities, a changing count
#include "magtrack/cold_start.hpp"        // the grid search for a magnet with no prior pose
#include "magtrack/tracker.hpp"           // warm start, cold start, loss of track
// calibration: counts to tesla
#include "magtrack/calibration.hpp"       // Eqs. 1-4: ellipsoid and alignment fits, quality, temperature
#include "magtrack/calibration_file.hpp"  // EEPROM image / CSV in, JSON calibration file in and out
// sim: the synthetic sensor model and the simulated device
#include "magtrack/sim.hpp"               // the synthetic sensor model
#include "magtrack/sim_device.hpp"        // the simulated device: scenes, wire, exact calibration
