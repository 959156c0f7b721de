// The one exception type libmagtrack throws, for errors outside the real-time path (bad files, bad
// options, bad geometry, a device that cannot be opened). The real-time path reports through status
// values instead and never throws.
//
// kind() tells a program what the user can do about it: kInvalidInput (a bad option, file or spec:
// fix the input; a command-line tool exits 2) or kUnavailable (the input was fine but the run could not
// be done: a device that does not answer, an unwritable output; exit 1).
#pragma once

#include "magtrack/export.hpp"

#include <stdexcept>
#include <string>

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

}  // namespace magtrack
