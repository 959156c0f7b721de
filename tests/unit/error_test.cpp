// name_options: the front ends' names for the library's option fields in its messages.
#include "magtrack/error.hpp"

#include <gtest/gtest.h>

#include <array>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include "magtrack/session.hpp"
#include "option_flags.hpp"

namespace magtrack {
namespace {

constexpr std::array<OptionName, 3> kNames{{
    {"SessionOptions::frame_rate_hz", "--rate"},
    {"SessionOptions::speed", "--speed"},
    {"SessionOptions::speed", "the second entry for a field is never used"},
}};

TEST(NameOptions, ReplacesWholeFieldsOnly) {
  EXPECT_EQ(name_options("SessionOptions::frame_rate_hz: must be zero or a positive number", kNames),
            "--rate: must be zero or a positive number");
  EXPECT_EQ(name_options("SessionOptions::speed and SessionOptions::frame_rate_hz", kNames), "--speed and --rate");
  // A longer identifier, or a field of another scope, is not the field.
  EXPECT_EQ(name_options("SessionOptions::speedup", kNames), "SessionOptions::speedup");
  EXPECT_EQ(name_options("Other::SessionOptions::speed", kNames), "Other::SessionOptions::speed");
  EXPECT_EQ(name_options("MySessionOptions::speed", kNames), "MySessionOptions::speed");
  EXPECT_EQ(name_options("", kNames), "");
  EXPECT_EQ(name_options("no field here", {}), "no field here");
}

// Each tool names its own flag for replacing an existing output.
TEST(NameOptions, TheOverwriteFlagIsEachTools) {
  const std::string message = "'a.json' already exists and would be replaced: use Overwrite::kReplace to replace it";
  EXPECT_EQ(cli::with_cli_flags(message), "'a.json' already exists and would be replaced: use --force to replace it");
  EXPECT_EQ(cli::with_cli_flags(message, "--overwrite"),
            "'a.json' already exists and would be replaced: use --overwrite to replace it");
}

// Every field an option error of the Session names has a flag in the command-line tools' table
// (tools/common/option_flags.hpp), so the tools never show a field name.
TEST(NameOptions, TheToolsNameEveryFieldOfTheSessionsOptionErrors) {
  std::vector<std::function<void(SessionOptions&)>> breakages = {
      [](SessionOptions& o) { o.simulation->rate_hz = 0; },
      [](SessionOptions& o) { o.simulation->noise_ut = -1; },
      [](SessionOptions& o) { o.simulation->corrupt = 2; },
      [](SessionOptions& o) { o.simulation->temperature_c = std::numeric_limits<double>::infinity(); },
      [](SessionOptions& o) { o.simulation->scene = "square"; },
      [](SessionOptions& o) { o.magnets = 0; },
      [](SessionOptions& o) { o.magnets = 2, o.motion.smoother_lag = 3; },
      [](SessionOptions& o) { o.num_sensors = 99; },
      [](SessionOptions& o) { o.speed = 0; },
      [](SessionOptions& o) { o.frame_rate_hz = -1; },
      [](SessionOptions& o) { o.noise_model_ut = -1; },
      [](SessionOptions& o) { o.max_chi2_dof = -1; },
      [](SessionOptions& o) { o.max_duration_s = -1; },
      [](SessionOptions& o) { o.temperature_interval_s = -1; },
      [](SessionOptions& o) { o.temperature_c = std::numeric_limits<double>::infinity(); },
      [](SessionOptions& o) { o.silence_timeout_s = -1; },
      [](SessionOptions& o) { o.read_bytes = 1; },
      [](SessionOptions& o) { o.calibrate = false; },
  };
  for (std::size_t i = 0; i < breakages.size(); ++i) {
    SessionOptions o;
    o.simulation = SimulationOptions{};
    breakages[i](o);
    std::string why;
    ASSERT_FALSE(o.IsValid(&why)) << "breakage " << i;
    EXPECT_NE(why.find("Options::"), std::string::npos) << "breakage " << i << " names no field: " << why;
    const std::string shown = cli::with_cli_flags(why);
    EXPECT_EQ(shown.find("Options::"), std::string::npos) << "breakage " << i << ": " << why << " -> " << shown;
  }
}

}  // namespace
}  // namespace magtrack
