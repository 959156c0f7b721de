// The command-line tools' names for the library's option fields: the library's messages name fields
// ("SessionOptions::frame_rate_hz must be ..."), the tools show their flags ("--rate must be ...").
#pragma once

#include <magtrack/error.hpp>

#include <array>
#include <string>
#include <string_view>

namespace magtrack::cli {

inline constexpr std::array<OptionName, 29> kOptionFlags{{
    {"SimulationOptions::rate_hz", "--rate"},
    {"SimulationOptions::noise_ut", "--noise-uT"},
    {"SimulationOptions::corrupt", "--corrupt"},
    {"SimulationOptions::temperature_c", "--temperature"},
    {"SimulationOptions::magnet", "--sim-magnet"},
    {"SimulationOptions::scene", "--scene"},
    {"SessionOptions::simulation", "--simulate"},
    {"SessionOptions::magnets", "--magnets"},
    {"SessionOptions::motion", "--filter/--smooth"},
    {"SessionOptions::num_sensors", "--sensors"},
    {"SessionOptions::speed", "--speed"},
    {"SessionOptions::frame_rate_hz", "--rate"},
    {"SessionOptions::noise_model_ut", "--noise-model-uT"},
    {"SessionOptions::max_chi2_dof", "--max-chi2"},
    {"SessionOptions::max_duration_s", "--duration"},
    {"SessionOptions::temperature_interval_s", "--temperature-interval"},
    {"SessionOptions::temperature_c", "--temperature"},
    {"SessionOptions::silence_warning_s", "--timeout-ms"},
    {"SessionOptions::silence_timeout_s", "--silence-timeout"},
    {"SessionOptions::array_file", "--array"},
    {"SessionOptions::calibration_file", "--calibration"},
    {"SessionOptions::realtime", "--realtime"},
    {"SessionOptions::track", "tracking"},
    {"SessionOptions::calibrate", "calibration"},
    {"SessionOptions::read_bytes", "the read size"},
    {"SessionOptions::read_wait", "the read wait"},
    {"SourceOptions::rate_hz", "--rate"},
    {"SourceOptions::speed", "--speed"},
    {"SourceOptions::realtime", "--realtime"},
}};

// `message` with the library's option fields named by the tools' flags; Overwrite::kReplace is the tool's
// flag that replaces an existing output (magtrack-cli's --force, magtrack-calibrate's --overwrite).
inline std::string with_cli_flags(std::string_view message, std::string_view overwrite_flag = "--force") {
  const std::array<OptionName, 1> overwrite{{{"Overwrite::kReplace", overwrite_flag}}};
  return name_options(name_options(message, overwrite), kOptionFlags);
}

}  // namespace magtrack::cli
