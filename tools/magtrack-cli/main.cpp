// magtrack-cli: tracking from the command line. Thin: argument parsing here, the pipeline in track.cpp,
// the precision planner in plan.cpp.
//
// Exit codes: 0 ok (also --help, --version), 1 runtime failure, 2 usage error or bad input.
#include <CLI/CLI.hpp>
#include <fmt/core.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstdint>
#include <cstdio>
#include <exception>
#include <map>
#include <string>

#include "magtrack/version.hpp"
#include "plan.hpp"
#include "track.hpp"

namespace {

constexpr int kExitOk = 0;
constexpr int kExitRuntime = 1;
constexpr int kExitUsage = 2;

const std::map<std::string, magtrack::cli::OutputFormat> kFormats{{"csv", magtrack::cli::OutputFormat::kCsv},
                                                                   {"jsonl", magtrack::cli::OutputFormat::kJsonl}};

// Number validators with messages that say what is wanted (CLI11's own print the whole double range).
using magtrack::cli::parse_number;
const CLI::Validator kPositive(
    [](std::string& text) -> std::string {
      double x = 0.0;
      if (!parse_number(text, x) || !(x > 0.0)) return "'" + text + "' is not a positive number";
      return {};
    },
    "POSITIVE", "positive");
const CLI::Validator kNonNegative(
    [](std::string& text) -> std::string {
      double x = 0.0;
      if (!parse_number(text, x) || !(x >= 0.0)) return "'" + text + "' is not zero or a positive number";
      return {};
    },
    ">=0", "non-negative");
const CLI::Validator kCount(
    [](std::string& text) -> std::string {
      const bool digits = !text.empty() && text.find_first_not_of("0123456789") == std::string::npos;
      errno = 0;
      if (digits) static_cast<void>(std::strtoull(text.c_str(), nullptr, 10));
      if (!digits || errno == ERANGE) return "'" + text + "' is not a whole number in 0..2^64-1";
      return {};
    },
    "COUNT", "count");
const CLI::Validator kProbability(
    [](std::string& text) -> std::string {
      double x = 0.0;
      if (!parse_number(text, x) || !(x >= 0.0 && x <= 1.0)) return "'" + text + "' is not a probability in [0, 1]";
      return {};
    },
    "0..1", "probability");

// Options shared by `track` and `demo`.
void add_sim_options(CLI::App* cmd, magtrack::cli::TrackConfig& cfg, std::string& format) {
  cmd->add_option("--scene", cfg.scene, "Simulated scene: circle (paper Fig. 5), static, zsweep (Fig. 7), rotating (Fig. 6)")
      ->check(CLI::IsMember({"circle", "static", "zsweep", "rotating"}))
      ->capture_default_str();
  cmd->add_option("--rate", cfg.rate_hz, "Simulated frame rate, Hz")->check(kPositive)->capture_default_str();
  cmd->add_option("--seed", cfg.seed, "Seed of the sensor errors, noise and transport (same seed, same output)")
      ->check(kCount)
      ->capture_default_str();
  cmd->add_option("--noise-uT", cfg.noise_ut, "Sensor noise per axis, uT")
      ->check(kNonNegative)
      ->capture_default_str();
  cmd->add_option("--array", cfg.array_file, "Sensor array JSON file (docs/geometry.md); default: the paper 3+5 array")
      ->check(CLI::ExistingFile);
  cmd->add_option("--format", format, "Output format: csv or jsonl")
      ->check(CLI::IsMember({"csv", "jsonl"}))
      ->capture_default_str();
  cmd->add_flag("-q,--quiet", cfg.quiet, "No summary and no live line on stderr");
  cmd->add_flag("--no-timing", cfg.no_timing, "Omit the fit_us column (output then depends on the arguments only)");
  cmd->add_flag("--truth", cfg.truth, "Append the simulator's truth, the position error and the Cramer-Rao bound");
  cmd->add_flag("--realtime", cfg.realtime, "Pace the simulated device at --rate in wall-clock time");
  cmd->add_option("--corrupt", cfg.corrupt, "Probability per frame of one flipped bit on the wire (exercises the decoder)")
      ->check(kProbability)
      ->capture_default_str();
  cmd->add_option("--max-chi2", cfg.max_chi2_dof, "A fit with a larger chi2/dof is lost: re-run the cold start (0: the Tracker's chi-square test)")
      ->check(kNonNegative)
      ->capture_default_str();
}

template <typename F>
int run(F&& body) {
  try {
    return body();
  } catch (const magtrack::cli::UsageError& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", e.what());
    return kExitUsage;
  } catch (const magtrack::cli::RuntimeFailure& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", e.what());
    return kExitRuntime;
  } catch (const std::exception& e) {
    fmt::print(stderr, "magtrack-cli: error: {}\n", e.what());
    return kExitRuntime;
  }
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"magtrack-cli: track a permanent magnet with a magnetometer array", "magtrack-cli"};
  app.set_version_flag("--version", std::string("magtrack-cli ") + magtrack::library_version());
  app.require_subcommand(1);
  app.footer("Exit codes: 0 ok, 1 runtime failure, 2 usage error or bad input. Documentation: docs/cli.md\n");

  // track
  magtrack::cli::TrackConfig track_cfg;
  std::string track_format = "csv";
  std::uint64_t track_frames = 1000;
  CLI::App* track = app.add_subcommand("track", "Track the magnet and write one pose per frame");
  track->add_flag("--simulate", track_cfg.simulate,
                  "Use the simulated array (sensor errors on), through the wire format and the frame decoder");
  track->add_option("--frames", track_frames, "Frames to simulate; 0: until interrupted (Ctrl-C)")
      ->check(kCount)
      ->capture_default_str();
  track->add_option("-o,--output", track_cfg.output, "Output file; - for stdout")->capture_default_str();
  add_sim_options(track, track_cfg, track_format);
  track->footer("Example: magtrack-cli track --simulate --scene circle --frames 2000 -o poses.csv\n");

  // demo
  magtrack::cli::TrackConfig demo_cfg;
  std::string demo_format = "csv";
  demo_cfg.output = "demo.csv";
  CLI::App* demo = app.add_subcommand(
      "demo", "Same as 'track --simulate --frames 2000 --scene circle -o demo.csv', with the summary");
  demo->add_option("-o,--output", demo_cfg.output, "Output file; - for stdout")->capture_default_str();
  add_sim_options(demo, demo_cfg, demo_format);

  // plan
  magtrack::cli::PlanConfig plan_cfg;
  std::string plan_format = "table";
  CLI::App* plan = app.add_subcommand(
      "plan", "Map the Cramer-Rao position precision of an array over a box of magnet positions (no device)");
  plan->add_option("--array", plan_cfg.array_file, "Sensor array JSON file (docs/geometry.md); default: the paper 3+5 array")
      ->check(CLI::ExistingFile);
  plan->add_option("--x-mm", plan_cfg.x_mm, "Magnet x levels, mm: START:END:STEP (ends included) or one value")
      ->capture_default_str();
  plan->add_option("--y-mm", plan_cfg.y_mm, "Magnet y levels, mm")->capture_default_str();
  plan->add_option("--z-mm", plan_cfg.z_mm, "Magnet z levels, mm (one table per level)")->capture_default_str();
  plan->add_option("--moment-Am2", plan_cfg.moment_am2, "Magnet moment |m|, A m^2 (default: the paper's 2 x 0.5 mm NdFeB disc)")
      ->check(kPositive)
      ->capture_default_str();
  plan->add_option("--noise-uT", plan_cfg.noise_ut, "Sensor noise per axis, uT")->check(kPositive)->capture_default_str();
  plan->add_option("--b0-uT", plan_cfg.b0_ut, "Ambient (background) field X,Y,Z in the array frame, uT")
      ->capture_default_str();
  plan->add_option("--params", plan_cfg.params,
                   "Fit model: 9 (free moment and background), 8 (|m| known), 7 (|m| and |B0| known)")
      ->check(CLI::IsMember({9, 8, 7}))
      ->capture_default_str();
  plan->add_option("--format", plan_format, "Output format: table, csv or jsonl")
      ->check(CLI::IsMember({"table", "csv", "jsonl"}))
      ->capture_default_str();
  plan->add_option("-o,--output", plan_cfg.output, "Output file; - for stdout")->capture_default_str();
  plan->footer("Example: magtrack-cli plan --z-mm 20:40:5 --noise-uT 0.15 --params 8\n");

  // CLI11 reports an unknown first word only as "A subcommand is required"; name it instead.
  if (argc > 1 && argv[1][0] != '-') {
    std::string names;
    bool known = false;
    for (const CLI::App* sub : app.get_subcommands([](CLI::App*) { return true; })) {
      known = known || sub->get_name() == argv[1];
      names += (names.empty() ? "" : ", ") + sub->get_name();
    }
    if (!known) {
      fmt::print(stderr, "magtrack-cli: error: '{}' is no subcommand; use one of: {} (see magtrack-cli --help)\n",
                 argv[1], names);
      return kExitUsage;
    }
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);  // prints help/version (rc 0) or the error and a hint
    return rc == 0 ? kExitOk : kExitUsage;
  }

  if (*track) {
    track_cfg.frames = track_frames;
    track_cfg.format = kFormats.at(track_format);
    return run([&] { return magtrack::cli::run_track(track_cfg); });
  }
  if (*demo) {
    demo_cfg.simulate = true;
    demo_cfg.frames = 2000;
    demo_cfg.format = kFormats.at(demo_format);
    return run([&] { return magtrack::cli::run_track(demo_cfg); });
  }
  if (*plan) {
    const std::map<std::string, magtrack::cli::PlanFormat> formats{{"table", magtrack::cli::PlanFormat::kTable},
                                                                   {"csv", magtrack::cli::PlanFormat::kCsv},
                                                                   {"jsonl", magtrack::cli::PlanFormat::kJsonl}};
    plan_cfg.format = formats.at(plan_format);
    return run([&] { return magtrack::cli::run_plan(plan_cfg); });
  }
  return kExitUsage;
}
