// The one exception type libmagtrack throws, for errors outside the real-time path (bad files, bad
// options, bad geometry, a device that cannot be opened). The real-time path reports through status
// values instead and never throws.
//
// kind() tells a program what the user can do about it: kInvalidInput (a bad option, file or spec:
// fix the input; a command-line tool exits 2) or kUnavailable (the input was fine but the run could not
// be done: a device that does not answer, an unwritable output; exit 1).
#pragma once

#include "magtrack/export.hpp"

#include <span>
#include <stdexcept>
#include <string>
#include <string_view>

namespace magtrack {

enum class ErrorKind { kInvalidInput, kUnavailable };

class MAGTRACK_EXPORT Error : public std::runtime_error {
 public:
  explicit Error(const std::string& what, ErrorKind kind = ErrorKind::kInvalidInput)
      : std::runtime_error(what), kind_(kind) {}
  explicit Error(const char* what, ErrorKind kind = ErrorKind::kInvalidInput) : std::runtime_error(what), kind_(kind) {}
  ErrorKind kind() const noexcept { return kind_; }

 private:
  ErrorKind kind_;
};

// The library's messages name an option by its field ("SessionOptions::frame_rate_hz must be ..."), never
// by a command-line flag; a front end that calls the option otherwise (the CLI's --rate, a Python
// keyword) renames the fields in the messages it shows.
struct OptionName {
  std::string_view field;  // as the messages write it: "SessionOptions::frame_rate_hz"
  std::string_view name;   // what the front end calls it: "--rate"
};
// `message` with every whole occurrence of a field of `names` (not followed by more of an identifier)
// replaced by its name; the first entry for a field wins.
MAGTRACK_EXPORT std::string name_options(std::string_view message, std::span<const OptionName> names);

}  // namespace magtrack
