// The one exception type libmagtrack throws, for errors outside the real-time path (bad files, bad
// options, bad geometry). The real-time path reports through status values instead and never throws.
#pragma once

#include <stdexcept>
#include <string>

namespace magtrack {

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace magtrack
