// magtrack-calibrate: calibration recordings (EEPROM images or CSVs of raw counts) -> calibration file.
// One recording: calibrate(); several, taken at different temperatures: calibrate_over_temperature().
// Thin: reading, calibrating and the file format are libmagtrack's (calibration.hpp, calibration_file.hpp);
// this parses arguments, prints the table and the verdict, and draws the report (report.cpp).
//
// Exit codes (docs/calibrate.md): 0 accepted (also --help, --version), 1 rejected by a quality gate, the
// precision gate included unless --accept-imprecise (the calibration file is then written only with --force), 2 usage error or input no calibration can come
// from (unreadable, corrupt, too few readings, all identical).
#include <CLI/CLI.hpp>
#include <fmt/core.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <exception>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "option_flags.hpp"
#include "magtrack/calibration.hpp"
#include "magtrack/calibration_file.hpp"
#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "magtrack/geometry.hpp"
#include "magtrack/version.hpp"
#include "number_options.hpp"
#include "progress_line.hpp"
#include "report.hpp"

namespace {

constexpr int kExitAccepted = 0;
constexpr int kExitRejected = 1;
constexpr int kExitBadInput = 2;

struct Config {
  std::vector<std::string> inputs;
  std::string output;
  std::string input_format = "auto";
  int range_ut = 0;  // 0: not given
  double field_ut = std::numeric_limits<double>::quiet_NaN();
  double temperature_c = std::numeric_limits<double>::quiet_NaN();
  std::string serial;
  std::string array_file;
  std::string loss = "none";
  std::string residual = "algebraic";
  std::string report;
  bool force = false;
  bool overwrite = false;  // replace existing -o / --report files
  bool accept_imprecise = false;  // the precision gate warns instead of rejecting
  magtrack::cli::ProgressMode progress = magtrack::cli::ProgressMode::kAuto;
};

struct BadInput : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// An image is at most 1 MiB, a CSV at most 256 MiB (docs/cli.md, Limits); only a regular file is read.
std::string read_bytes(const std::string& path) {
  try {
    return magtrack::read_regular_file(path, magtrack::kMaxCalibrationCsvBytes, "calibration recording");
  } catch (const magtrack::Error& e) {
    throw BadInput(e.what());
  }
}

// Refuses outputs that are the input (or --array), or that exist without --overwrite.
void check_outputs(const Config& cfg) {
  std::vector<std::filesystem::path> inputs(cfg.inputs.begin(), cfg.inputs.end());
  inputs.emplace_back(cfg.array_file);
  for (const std::string& out : {cfg.output, cfg.report}) {
    if (out.empty()) continue;
    try {
      magtrack::refuse_output_over_input(out, inputs);
    } catch (const magtrack::Error& e) {
      throw BadInput(e.what());
    }
    std::error_code same_ec;
    if (!cfg.output.empty() && !cfg.report.empty() &&
        std::filesystem::weakly_canonical(cfg.output, same_ec) == std::filesystem::weakly_canonical(cfg.report, same_ec))
      throw BadInput(fmt::format("-o and --report are the same file '{}'", out));
    std::error_code ec;
    if (!cfg.overwrite && std::filesystem::exists(out, ec) && !std::filesystem::is_character_file(out, ec))
      throw BadInput(fmt::format("'{}' already exists and would be replaced: use --overwrite to replace it, or write "
                                 "elsewhere", out));
  }
}

void write_output(const std::string& path, const std::string& bytes, bool overwrite) {
  try {
    magtrack::write_file_atomically(path, bytes, overwrite ? magtrack::Overwrite::kReplace : magtrack::Overwrite::kRefuse);
  } catch (const magtrack::Error& e) {
    throw BadInput(e.what());
  }
}

// A file with the magic, or with bytes no CSV has (NUL, other control characters), is read as an image.
bool is_binary(const std::string& bytes) {
  const auto* p = reinterpret_cast<const std::uint8_t*>(bytes.data());
  if (magtrack::looks_like_calibration_image({p, bytes.size()})) return true;
  for (std::size_t i = 0; i < bytes.size() && i < 4096; ++i) {
    const std::uint8_t c = p[i];
    if (c < 0x20 && c != '\n' && c != '\r' && c != '\t') return true;
    if (c == 0xFF || c == 0xFE) return true;  // never in UTF-8 text: an (erased) EEPROM image
  }
  return false;
}

std::string utc_now() {
  const std::time_t t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

std::string fmt_temperature(double t) { return std::isfinite(t) ? fmt::format("{:.1f} C", t) : "unknown"; }

// One recording -> CalibrationSet; `source` describes it.
magtrack::CalibrationSet load_set(const Config& cfg, const std::string& input, std::string& source) {
  const std::string bytes = read_bytes(input);
  const bool image = cfg.input_format == "image" || (cfg.input_format == "auto" && is_binary(bytes));
  if (image && bytes.size() > magtrack::kMaxCalibrationImageBytes)
    throw BadInput(fmt::format("{}: {} bytes, over the {} MiB limit for a calibration image (docs/cli.md, Limits)",
                               input, bytes.size(), magtrack::kMaxCalibrationImageBytes >> 20));
  magtrack::CalibrationSet set;
  try {
    if (image) {
      magtrack::CalibrationImageInfo info;
      set = magtrack::read_calibration_image(
          {reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size()}, &info);
      const int image_range = info.range_code == 1 ? 200 : 500;
      if (cfg.range_ut != 0 && cfg.range_ut != image_range)
        throw BadInput(fmt::format("{}: --range {} disagrees with the image, recorded at +-{} uT", input, cfg.range_ut,
                                   image_range));
      source = fmt::format("EEPROM image, {} bytes, map 0x{:02X}, {} Sa/s, CRC 0x{:04X} ok", info.image_bytes,
                           info.sensor_map, info.rate_hz, info.crc);
    } else {
      const int range = cfg.range_ut == 0 ? 500 : cfg.range_ut;
      set = magtrack::read_calibration_csv(bytes, range == 200 ? 13.2 : 6.6, range, cfg.temperature_c);
      source = fmt::format("CSV, range +-{} uT{}", range, cfg.range_ut == 0 ? " (default; --range to change)" : "");
    }
  } catch (const magtrack::Error& e) {
    throw BadInput(fmt::format("{}: {}", input, e.what()));
  }
  if (std::isfinite(cfg.temperature_c)) set.temperature_c = cfg.temperature_c;
  const std::size_t kk = set.num_sensors, nn = set.readings();
  const std::size_t parameters = 12 * kk - 3;
  if (nn < parameters)
    throw BadInput(fmt::format("{}: {} readings of {} sensors, fewer than the {} parameters to determine (9K + 3(K - 1)); "
                               "record hundreds (the paper uses 2000)",
                               input, nn, kk, parameters));
  return set;
}

magtrack::CalibrationOptions calibration_options(const Config& cfg, const magtrack::CalibrationSet& set) {
  magtrack::CalibrationOptions options;
  if (!cfg.array_file.empty()) {
    try {
      options = magtrack::options_for_array(magtrack::SensorArray::load(cfg.array_file), set, options);
    } catch (const magtrack::Error& e) {
      throw BadInput(e.what());
    }
  }
  options.field_magnitude_ut = cfg.field_ut;
  options.loss = cfg.loss == "huber" ? magtrack::RobustLoss::kHuber
                                     : (cfg.loss == "cauchy" ? magtrack::RobustLoss::kCauchy : magtrack::RobustLoss::kNone);
  options.residual = cfg.residual == "geometric" ? magtrack::CalibrationResidual::kGeometric
                                                 : magtrack::CalibrationResidual::kAlgebraic;
  options.precision_gate = !cfg.accept_imprecise;
  return options;
}

// The set the report draws: the only one, or the one nearest the reference temperature.
std::size_t report_set(const std::vector<magtrack::CalibrationSet>& sets, const magtrack::Calibration& cal) {
  std::size_t best = 0;
  for (std::size_t j = 1; j < sets.size(); ++j)
    if (std::abs(sets[j].temperature_c - cal.temperature_c) < std::abs(sets[best].temperature_c - cal.temperature_c))
      best = j;
  return best;
}

int run(const Config& cfg) {
  check_outputs(cfg);
  if (cfg.inputs.size() > 1 && std::isfinite(cfg.temperature_c))
    throw BadInput("--temperature applies to a single recording; with several, each carries its own (an image "
                   "records it, a CSV takes a '# temperature_c: 35' line)");
  std::vector<magtrack::CalibrationSet> sets;
  std::vector<std::string> sources;
  for (const std::string& input : cfg.inputs) {
    sources.emplace_back();
    sets.push_back(load_set(cfg, input, sources.back()));
  }
  magtrack::CalibrationOptions options = calibration_options(cfg, sets[0]);
  // Every set's refinement steps (2K - 1 each) on one line: the library counts them per set.
  magtrack::cli::ProgressLine progress(magtrack::cli::progress_wanted(cfg.progress, false), "calibrate",
                                       magtrack::cli::ProgressLine::Unit::kCount, "steps");
  const double total_steps = static_cast<double>(sets.size() * (2 * std::max<std::size_t>(sets[0].num_sensors, 1) - 1));
  double steps = 0.0;
  if (progress.shown()) options.progress = [&](const magtrack::CalibrationProgress&) { progress.update(++steps, total_steps); };

  magtrack::Calibration cal;
  try {
    cal = sets.size() == 1 ? magtrack::calibrate(sets[0], options) : magtrack::calibrate_over_temperature(sets, options);
  } catch (const magtrack::Error& e) {
    throw BadInput(sets.size() == 1 ? fmt::format("{}: {}", cfg.inputs[0], e.what()) : std::string(e.what()));
  }
  progress.finish();
  cal.device_serial = cfg.serial;
  cal.date = utc_now();

  fmt::print("magtrack-calibrate {}:", magtrack::library_version());
  for (std::size_t j = 0; j < sets.size(); ++j) {
    fmt::print("{}{}\n  {}\n  {} sensors (ids", j == 0 ? " " : "  ", cfg.inputs[j], sources[j], sets[j].num_sensors);
    for (int id : cal.ids) fmt::print(" {}", id);
    fmt::print("), {} readings, temperature {}{}\n", sets[j].readings(), fmt_temperature(sets[j].temperature_c),
               cfg.serial.empty() ? "" : ", serial " + cfg.serial);
  }
  fmt::print("\n{}", cal.summary);

  if (!cfg.report.empty()) {
    const std::size_t j = report_set(sets, cal);
    write_output(cfg.report,
                 magtrack::calibrate_tool::svg_report(sets[j], cal, options,
                                                      "magtrack calibration: " +
                                                          std::filesystem::path(cfg.inputs[j]).filename().string()),
                 cfg.overwrite);
    fmt::print("report: {}\n", cfg.report);
  }
  if (!cfg.output.empty()) {
    if (cal.accepted || cfg.force) {
      try {
        magtrack::save_calibration(cal, cfg.output,
                                   cfg.overwrite ? magtrack::Overwrite::kReplace : magtrack::Overwrite::kRefuse);
      } catch (const magtrack::Error& e) {
        throw BadInput(e.what());
      }
      fmt::print("calibration: {}{}\n", cfg.output, cal.accepted ? "" : " (rejected, written because of --force)");
    } else {
      fmt::print("calibration: {} not written (rejected; --force writes it anyway)\n", cfg.output);
    }
  }
  return cal.accepted ? kExitAccepted : kExitRejected;
}

}  // namespace

int main(int argc, char** argv) {
  Config cfg;
  CLI::App app{"magtrack-calibrate: compute a sensor-array calibration from a recording (paper Section 5)",
               "magtrack-calibrate"};
  app.set_version_flag("--version", std::string("magtrack-calibrate ") + magtrack::library_version());
  app.add_option("DUMP", cfg.inputs,
                 "The recording: an EEPROM image (as 'magtrack-cli download' or the console's 'image' command gives "
                 "it; docs/calibration-image.md) or a CSV of raw counts (header s0x,s0y,s0z,s1x,...). Several, taken "
                 "at different temperatures (each image carries its own; a CSV takes a '# temperature_c: 35' line): a "
                 "temperature-compensated calibration")
      ->required();
  app.add_option("-o,--output", cfg.output, "Calibration file to write (JSON, docs/calibration.md)");
  app.add_option("--input-format", cfg.input_format, "auto (image if it starts with MTCL or is binary), image or csv")
      ->check(CLI::IsMember({"auto", "image", "csv"}))
      ->capture_default_str();
  app.add_option("--range", cfg.range_ut, "Range the CSV was recorded at, uT: 500 (6.6 LSB/uT, default) or 200 "
                                          "(13.2 LSB/uT); an image carries its own")
      ->check(CLI::IsMember({200, 500}));
  app.add_option("--field-uT", cfg.field_ut, "Ambient field modulus B0, uT (scalar magnetometer or geomagnetic model); "
                                             "default: arbitrary scale")
      ->check(magtrack::tools::number_in(0.0, 1000.0, true, "uT"));
  app.add_option("--temperature", cfg.temperature_c,
                 "Temperature of the recording, degC (overrides the image's or the CSV's; one recording only)")
      ->check(magtrack::tools::number_in(-60.0, 150.0, false, "degC"));
  app.add_option("--serial", cfg.serial, "Device serial number, stored in the calibration file");
  app.add_option("--array", cfg.array_file, "Sensor array JSON (docs/geometry.md): ids and nominal orientations; the "
                                            "calibration then outputs the array frame and checks each mounting")
      ->check(CLI::ExistingFile);
  app.add_option("--loss", cfg.loss, "Robust loss: none, huber or cauchy")
      ->check(CLI::IsMember({"none", "huber", "cauchy"}))
      ->capture_default_str();
  app.add_option("--residual", cfg.residual, "Stage-1 residual: algebraic (Eq. 1) or geometric")
      ->check(CLI::IsMember({"algebraic", "geometric"}))
      ->capture_default_str();
  app.add_option("--report", cfg.report, "Write an SVG report (raw and corrected points, residuals, E_k)");
  app.add_flag("--force", cfg.force, "Write the calibration file even when a quality gate rejects it");
  magtrack::cli::add_progress_options(&app, cfg.progress, "the calibration's progress (refinement steps done)");
  app.add_flag("--accept-imprecise", cfg.accept_imprecise,
               "Accept parameters the precision gate finds poorly determined (sigmas above the bounds of "
               "docs/calibrate.md), with a warning; the other gates still apply");
  app.add_flag("--overwrite", cfg.overwrite,
               "Replace existing -o and --report files (never the input; --force keeps its meaning: write a rejected "
               "calibration)");
  app.footer("Exit codes: 0 accepted, 1 rejected by a quality gate, 2 usage error or unreadable input.\n"
             "Example: magtrack-calibrate cal.bin --field-uT 48.2 --serial 42 -o cal.json --report cal.svg\n"
             "Temperature compensation: magtrack-calibrate cold.bin warm.bin -o cal.json\n"
             "Documentation: docs/calibrate.md\n");
  magtrack::tools::refuse_non_finite_numbers(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? kExitAccepted : kExitBadInput;
  }
  try {
    return run(cfg);
  } catch (const BadInput& e) {
    std::fprintf(stderr, "magtrack-calibrate: error: %s\n", magtrack::cli::with_cli_flags(e.what(), "--overwrite").c_str());
    return kExitBadInput;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "magtrack-calibrate: error: %s\n", magtrack::cli::with_cli_flags(e.what(), "--overwrite").c_str());
    return kExitBadInput;
  }
}
