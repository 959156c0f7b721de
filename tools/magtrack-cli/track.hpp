// `track --simulate`: simulated array -> wire bytes -> FrameDecoder -> calibration -> fit -> rows.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>

#include "magtrack/geometry.hpp"
#include "output.hpp"

namespace magtrack::cli {

// Bad input found after parsing (e.g. an invalid array file): exit code 2.
class UsageError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};
// The run could not be done (e.g. output not writable): exit code 1.
class RuntimeFailure : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct TrackConfig {
  bool simulate = false;
  std::string scene = "circle";   // circle | static | zsweep | rotating
  std::uint64_t frames = 1000;    // 0: until interrupted
  double rate_hz = 100.0;
  std::uint64_t seed = 1;
  double noise_ut = 0.15;         // T per axis in uT
  std::string array_file;         // empty: the paper 3+5 array
  OutputFormat format = OutputFormat::kCsv;
  std::string output = "-";       // "-": stdout
  bool quiet = false;
  bool no_timing = false;
  bool truth = false;
  bool realtime = false;          // pace the simulated device at rate_hz in wall-clock time
  double corrupt = 0.0;           // probability per frame of one flipped bit on the wire
  double max_chi2_dof = 10.0;    // 0: the Tracker's chi-square test
};

// The array of --array FILE (the paper's 3 + 5 array when empty); a bad file is a UsageError that says
// where the format is described.
SensorArray load_array(const std::string& file);

// Runs the pipeline; returns the exit code. Throws UsageError / RuntimeFailure.
int run_track(const TrackConfig& config);

}  // namespace magtrack::cli
