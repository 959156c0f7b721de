// The magtrack Python module (magtrack._core; the package magtrack re-exports it): thin bindings over
// libmagtrack. Batch calls run their loops in C++ with the GIL released; see docs/python.md.
#include <magtrack/version.hpp>

#include "common.hpp"

PYBIND11_MODULE(_core, m) {
  namespace mb = magtrack::py_bindings;
  m.doc() = "magtrack: track a permanent magnet with an array of 3-axis magnetometers (SI units).";
  m.attr("__version__") = magtrack::library_version();
  mb::register_errors(m);
  mb::register_geometry(m);
  mb::register_calibration(m);
  mb::register_fit(m);
  mb::register_session(m);
  mb::register_data(m);
}
