#include "magtrack/version.hpp"

namespace magtrack {
const char* library_version() noexcept { return MAGTRACK_VERSION_STRING; }
}  // namespace magtrack
