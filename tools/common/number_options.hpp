// Number validators for the tools' CLI11 options: the whole text must be a finite number in the
// option's range, and the message says what is wanted without echoing more than a short prefix of what
// was given (CLI11's own print the converted value: 300 digits for 1e300).
#pragma once

#include <CLI/CLI.hpp>

#include <cmath>
#include <exception>
#include <string>

namespace magtrack::tools {

// The whole of `text` as a finite number.
inline bool parse_finite(const std::string& text, double& x) {
  try {
    std::size_t used = 0;
    x = std::stod(text, &used);
    return used == text.size() && std::isfinite(x);
  } catch (const std::exception&) {
    return false;
  }
}

// What the user typed, cut to 24 characters.
inline std::string shown(const std::string& text) {
  return "'" + (text.size() <= 24 ? text : text.substr(0, 21) + "...") + "'";
}

inline std::string number_text(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", x);
  return buf;
}

// A number in [lo, hi] (lo excluded when lo_open), e.g. number_in(0, 1000, false, "uT").
inline CLI::Validator number_in(double lo, double hi, bool lo_open, const std::string& unit) {
  const std::string range = (lo_open ? "(" : "[") + number_text(lo) + ", " + number_text(hi) + "]" +
                            (unit.empty() ? std::string() : " " + unit);
  return CLI::Validator(
      [=](std::string& text) -> std::string {
        double x = 0.0;
        if (!parse_finite(text, x)) return shown(text) + " is not a finite number (wanted: " + range + ")";
        if (x < lo || x > hi || (lo_open && x == lo)) return shown(text) + " is out of range " + range;
        return {};
      },
      range, "number in range");
}

// Every floating-point option of `app` and its subcommands refuses NaN and infinities (and text that is
// not wholly a number), whatever other check it has: CLI11 alone accepts "nan" and "inf".
inline void refuse_non_finite_numbers(CLI::App& app) {
  const CLI::Validator finite(
      [](std::string& text) -> std::string {
        double x = 0.0;
        return parse_finite(text, x) ? std::string() : shown(text) + " is not a finite number";
      },
      "", "finite");
  for (CLI::Option* o : app.get_options())
    if (o->get_type_name().rfind("FLOAT", 0) == 0) o->check(finite);
  for (CLI::App* sub : app.get_subcommands([](CLI::App*) { return true; })) refuse_non_finite_numbers(*sub);
}

}  // namespace magtrack::tools
