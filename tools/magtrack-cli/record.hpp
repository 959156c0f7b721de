// `record` (a source or the simulated array -> a recording file), `replay` (a recording -> its raw bytes,
// or a description) and `stream` (a source -> one row of raw counts, or of field, per frame).
#pragma once

#include <cstdint>
#include <limits>
#include <string>

#include "magtrack/defaults.hpp"
#include "output.hpp"
#include "progress_line.hpp"

namespace magtrack::cli {

struct RecordConfig {
  std::string source;             // as for track; empty with simulate
  bool simulate = false;
  std::string scene = "circle";
  double rate_hz = defaults::kFrameRateHz;
  std::uint64_t seed = 1;
  double noise_ut = defaults::kNoiseSigma * 1e6;
  double corrupt = 0.0;
  bool realtime = false;          // simulate: pace in wall-clock time; rec: source: by its times
  std::uint64_t frames = 0;       // stop after this many decoded frames (simulate: frames made); 0: all
  double duration_s = 0.0;        // stop after this long (0: no limit)
  std::string output;             // the recording file (required)
  std::string array_file;         // geometry to store (default: the source recording's; simulate: the array)
  std::string calibration_file;   // calibration JSON to store (opaque text)
  std::string device_id;          // identity to store (default: the source's)
  std::string note;
  std::size_t sensors = 0;        // K of the frames, for the frame count (0: the array's)
  int flush_ms = 200;
  bool quiet = false;
  ProgressMode progress = ProgressMode::kAuto;  // frames of --frames, or time of --duration, on stderr
  bool force = false;             // replace an existing output file
  double timeout_ms = 2000.0;     // live source: warn after this long without a byte
  double silence_timeout_s = 0.0; // live source: end the run (exit 1) after this long without a byte (0: never)
};
int run_record(const RecordConfig& config);

struct ReplayConfig {
  std::string recording;
  std::string output = "-";       // raw bytes to this file, - stdout
  bool info = false;              // describe only, emit no bytes
  bool realtime = false;
  double speed = 1.0;
  bool quiet = false;
  bool force = false;
};
int run_replay(const ReplayConfig& config);

struct StreamConfig {
  std::string source;
  bool field = false;             // field in uT (calibrated) instead of raw counts
  std::string calibration_file;
  std::string array_file;
  std::size_t sensors = 0;
  double rate_hz = 0.0;           // time_s = seq / rate (0: host time)
  bool realtime = false;
  double speed = 1.0;
  std::uint64_t frames = 0;
  OutputFormat format = OutputFormat::kCsv;
  std::string output = "-";
  bool quiet = false;
  bool force = false;
  double timeout_ms = 2000.0;
  double silence_timeout_s = 0.0;
};
int run_stream(const StreamConfig& config);

}  // namespace magtrack::cli
