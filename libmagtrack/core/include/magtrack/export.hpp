// MAGTRACK_EXPORT marks the public API: the shared library is built with hidden visibility, so it
// exports these declarations and nothing else (not its Ceres, fmt or Eigen instantiations, not its
// internals). Freestanding: the firmware includes wire.hpp and cal_image.hpp too.
#pragma once

#if defined(__GNUC__) || defined(__clang__)
#define MAGTRACK_EXPORT __attribute__((visibility("default")))
// For what an exported class declares but users never call: its Impl (members of a nested class
// otherwise take the exported class's visibility).
#define MAGTRACK_HIDDEN __attribute__((visibility("hidden")))
#else
#define MAGTRACK_EXPORT
#define MAGTRACK_HIDDEN
#endif
