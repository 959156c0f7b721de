#include "plan.hpp"

#include <fmt/core.h>
#include <fmt/format.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <iterator>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/error.hpp"
#include "magtrack/geometry.hpp"
#include "number_options.hpp"
#include "output.hpp"
#include "plan_svg.hpp"
#include "track.hpp"

namespace magtrack::cli {

namespace {

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> parts;
  std::string cur;
  for (const char c : s) {
    if (c == sep) {
      parts.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  parts.push_back(cur);
  return parts;
}


Eigen::Vector3d parse_b0_ut(const std::string& text) {
  const std::vector<std::string> parts = split(text, ',');
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  bool ok = parts.size() == 3;
  for (std::size_t i = 0; ok && i < 3; ++i) ok = tools::parse_finite(parts[i], b[static_cast<Eigen::Index>(i)]);
  if (!ok) throw UsageError(fmt::format("--b0-uT '{}': expected three numbers X,Y,Z in uT, e.g. 0,20,-42", text));
  return b * 1e-6;
}


// A sigma in mm in at most 6 characters.
std::string sigma_cell(double mm) {
  if (!std::isfinite(mm)) return "inf";
  if (mm < 0.01) return fmt::format("{:.4f}", mm);
  if (mm < 1.0) return fmt::format("{:.3f}", mm);
  if (mm < 10.0) return fmt::format("{:.2f}", mm);
  if (mm < 100.0) return fmt::format("{:.1f}", mm);
  if (mm < 100000.0) return fmt::format("{:.0f}", mm);
  return fmt::format("{:.0e}", mm);
}

char verdict_mark(const PrecisionPoint& p) {
  if (p.status == PointStatus::kTooClose) return 'x';
  switch (p.rule_worst.verdict) {
    case RuleVerdict::kOk: return ' ';
    case RuleVerdict::kTooFar: return '~';
    case RuleVerdict::kTooNear: return '^';
  }
  return '?';
}

std::string fmt_mm(double m) { return fmt::format("{:g}", m * 1e3); }

void write_table(std::FILE* out, const SensorArray& array, const PrecisionMap& map) {
  const PrecisionMapOptions& o = map.options;
  const Eigen::Vector3d b = o.background * 1e6;
  fmt::memory_buffer buf;
  auto it = std::back_inserter(buf);
  fmt::format_to(it,
                 "magtrack-cli plan: array '{}' ({} sensors), |m| {:.4g} A m^2, noise {:g} uT per axis, "
                 "B0 ({:g}, {:g}, {:g}) uT (|B0| {:.1f} uT), {} parameters, {} moment directions\n",
                 array.name, array.size(), o.moment_magnitude, o.noise_sigma * 1e6, b.x(), b.y(), b.z(), b.norm(),
                 o.num_parameters(), o.moment_directions.size());
  fmt::format_to(it,
                 "Cell: worst-case Cramer-Rao 1-sigma position error over the moment directions, mm "
                 "(sqrt of the covariance trace).\n"
                 "Mark: rule of thumb (paper Section 4: dipole field 1/10..10 x ambient on enough sensors for the "
                 "parameters)\n"
                 "      ' ' ok, '~' too far (field too weak), '^' too near (field too strong), "
                 "'x' at a sensor (not evaluated); inf: unobservable.\n");
  const std::size_t nx = map.xs.size(), ny = map.ys.size();
  for (std::size_t iz = 0; iz < map.zs.size(); ++iz) {
    int ok = 0, evaluated = 0;
    double best = PrecisionFigures::kInf;
    std::vector<double> sig;
    for (std::size_t iy = 0; iy < ny; ++iy)
      for (std::size_t ix = 0; ix < nx; ++ix) {
        const PrecisionPoint& p = map.at(ix, iy, iz);
        if (p.status == PointStatus::kTooClose) continue;
        ++evaluated;
        ok += p.rule_worst.verdict == RuleVerdict::kOk ? 1 : 0;
        best = std::min(best, p.worst.position);
        sig.push_back(p.worst.position);
      }
    std::string median = "-";
    if (!sig.empty()) {
      std::nth_element(sig.begin(), sig.begin() + static_cast<std::ptrdiff_t>(sig.size() / 2), sig.end());
      median = sigma_cell(sig[sig.size() / 2] * 1e3);
    }
    fmt::format_to(it, "\nz = {:.1f} mm: rule ok at {}/{} points; worst-case sigma best {} mm, median {} mm\n",
                   map.zs[iz] * 1e3, ok, evaluated, sigma_cell(best * 1e3), median);
    fmt::format_to(it, "{:>8}", "y\\x mm");
    for (std::size_t ix = 0; ix < nx; ++ix) fmt::format_to(it, " {:>6} ", fmt_mm(map.xs[ix]));
    buf.push_back('\n');
    for (std::size_t r = 0; r < ny; ++r) {
      const std::size_t iy = ny - 1 - r;  // +y at the top
      fmt::format_to(it, "{:>8}", fmt_mm(map.ys[iy]));
      for (std::size_t ix = 0; ix < nx; ++ix) {
        const PrecisionPoint& p = map.at(ix, iy, iz);
        const std::string cell = p.status == PointStatus::kTooClose ? "-" : sigma_cell(p.worst.position * 1e3);
        fmt::format_to(it, " {:>6}{}", cell, verdict_mark(p));
      }
      buf.push_back('\n');
    }
  }
  // No trailing blanks (a blank mark ends most lines).
  std::string text;
  text.reserve(buf.size());
  for (const char c : buf) {
    if (c == '\n')
      while (!text.empty() && text.back() == ' ') text.pop_back();
    text.push_back(c);
  }
  std::fwrite(text.data(), 1, text.size(), out);
}

std::vector<Column> plan_columns() {
  std::vector<Column> c;
  for (const char* n : {"x_mm", "y_mm", "z_mm", "nearest_mm"}) c.push_back({n, ".4f"});
  for (const char* prefix : {"", "med_"}) {
    for (const char* n : {"sigma_mm", "sigma_x_mm", "sigma_y_mm", "sigma_z_mm", "sigma_m_rel", "sigma_b0_uT"})
      c.push_back({std::string(prefix) + n, ".6g"});
  }
  c.push_back({"worst_direction", ".0f"});
  for (const char* prefix : {"", "med_"}) {
    c.push_back({std::string(prefix) + "ratio_max", ".6g"});
    c.push_back({std::string(prefix) + "ratio_median", ".6g"});
    c.push_back({std::string(prefix) + "sensors_in_range", ".0f"});
  }
  c.push_back({"status", ""});
  c.push_back({"rule", ""});
  return c;
}

void write_rows(std::FILE* out, OutputFormat format, const PrecisionMap& map) {
  RowWriter w(out, format, plan_columns());
  std::vector<double> v;
  for (const PrecisionPoint& p : map.points) {
    v.clear();
    for (int a = 0; a < 3; ++a) v.push_back(p.position[a] * 1e3);
    v.push_back(p.nearest_sensor * 1e3);
    for (const PrecisionFigures* f : {&p.worst, &p.median}) {
      v.push_back(f->position * 1e3);
      for (int a = 0; a < 3; ++a) v.push_back(f->position_axis[a] * 1e3);
      v.push_back(f->moment_relative);
      v.push_back(f->background * 1e6);
    }
    v.push_back(p.worst_direction >= 0 ? static_cast<double>(p.worst_direction) : std::nan(""));
    const bool evaluated = p.status != PointStatus::kTooClose;
    for (const RuleFigures* r : {&p.rule_worst, &p.rule_median}) {
      v.push_back(evaluated ? r->ratio_max : std::nan(""));
      v.push_back(evaluated ? r->ratio_median : std::nan(""));
      v.push_back(evaluated ? static_cast<double>(r->sensors_in_range) : std::nan(""));
    }
    w.write(v, std::vector<std::string_view>{to_string(p.status),
                                             evaluated ? to_string(p.rule_worst.verdict) : "none"});
  }
}

}  // namespace

GridAxis parse_range_mm(const std::string& option, const std::string& text) {
  const std::vector<std::string> parts = split(text, ':');
  double v[3] = {0.0, 0.0, 1.0};
  bool ok = parts.size() == 1 || parts.size() == 3;
  for (std::size_t i = 0; ok && i < parts.size(); ++i) ok = tools::parse_finite(parts[i], v[i]);
  if (!ok)
    throw UsageError(fmt::format("{} '{}': expected START:END:STEP in mm (e.g. -25:25:5) or one value", option, text));
  if (parts.size() == 1) v[1] = v[0];
  if (!(v[2] > 0.0)) throw UsageError(fmt::format("{} '{}': the step must be positive", option, text));
  if (v[1] < v[0]) throw UsageError(fmt::format("{} '{}': the end {:g} is below the start {:g}", option, text, v[1], v[0]));
  GridAxis a{v[0] * 1e-3, v[1] * 1e-3, v[2] * 1e-3};
  if (a.count() > 100000)
    throw UsageError(fmt::format("{} '{}': more than 100000 levels; use a larger step", option, text));
  return a;
}

int run_plan(const PlanConfig& cfg) {
  PrecisionMapOptions o;
  o.x = parse_range_mm("--x-mm", cfg.x_mm);
  o.y = parse_range_mm("--y-mm", cfg.y_mm);
  o.z = parse_range_mm("--z-mm", cfg.z_mm);
  if (!(cfg.moment_am2 > 0.0 && std::isfinite(cfg.moment_am2)))
    throw UsageError(fmt::format("--moment-Am2 {}: must be a positive number", cfg.moment_am2));
  o.moment_magnitude = cfg.moment_am2;
  if (!(cfg.noise_ut > 0.0 && std::isfinite(cfg.noise_ut)))
    throw UsageError(fmt::format("--noise-uT {}: must be a positive number", cfg.noise_ut));
  o.noise_sigma = cfg.noise_ut * 1e-6;
  o.background = parse_b0_ut(cfg.b0_ut);
  if (!o.set_parameters(cfg.params)) throw UsageError(fmt::format("--params {}: use 9, 8 or 7", cfg.params));
  std::string why;
  if (!o.IsValid(&why)) throw UsageError(why);
  const SensorArray array = load_array(cfg.array_file);
  if (3 * static_cast<int>(array.size()) < o.num_parameters())
    throw UsageError(fmt::format("--array: {} sensors give {} field components, fewer than the {} parameters",
                                 array.size(), 3 * array.size(), o.num_parameters()));

  PrecisionMap map;
  try {
    map = precision_map(array, o);
  } catch (const Error& e) {
    throw UsageError(e.what());
  }

  check_output(cfg.output, cfg.force, {}, {cfg.array_file});
  OutputFile output(cfg.output, cfg.force);
  std::FILE* out = output.get();
  switch (cfg.format) {
    case PlanFormat::kTable: write_table(out, array, map); break;
    case PlanFormat::kCsv: write_rows(out, OutputFormat::kCsv, map); break;
    case PlanFormat::kJsonl: write_rows(out, OutputFormat::kJsonl, map); break;
    case PlanFormat::kSvg: {
      const std::string picture = plan_svg(array, map);
      std::fwrite(picture.data(), 1, picture.size(), out);
      break;
    }
  }
  output.finish();
  return 0;
}

}  // namespace magtrack::cli
