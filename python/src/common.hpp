// Shared by the binding files: the exceptions, numpy argument checks that name the argument, and the
// pose row that track(), fit() and Session hand out (one numpy structured-array row per frame).
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include <magtrack/defaults.hpp>
#include <magtrack/dipole_fit.hpp>
#include <magtrack/session.hpp>
#include <magtrack/tracker.hpp>

namespace magtrack::py_bindings {

namespace py = pybind11;

// The keyword arguments' defaults (magtrack/defaults.hpp), in the module's units.
inline constexpr double kDefaultNoiseUt = defaults::kNoiseSigma * 1e6;

// ---- Exceptions ----------------------------------------------------------------------------------------
// magtrack.Error (every library error), magtrack.InvalidInputError (also a ValueError: fix the input) and
// magtrack.UnavailableError (also a RuntimeError: the input was fine, the run could not be done).
struct ErrorTypes {
  py::object error, invalid_input, unavailable;
};
const ErrorTypes& error_types();
void register_errors(py::module_& m);

// Raises magtrack.InvalidInputError with `message` (the C++ side throws magtrack::Error, which the
// module's translator turns into that exception).
[[noreturn]] void invalid(const std::string& message);
// FileNotFoundError naming `path` when it does not exist (what: "sensor array file").
void require_file(const std::string& path, const char* what);

// ---- numpy arguments -----------------------------------------------------------------------------------
// "(100, 7, 3)"
std::string shape_text(const py::array& a);
// A C-contiguous float64 copy (or view) of `obj`, which must be a real-valued array of shape
// (N, K, 3); a single frame (K, 3) is taken as N = 1. Errors name `name`.
py::array_t<double, py::array::c_style> frames_argument(const py::handle& obj, const char* name, std::size_t sensors);
// The same for integer counts (any integer dtype, values within the 14-bit range) as int16.
py::array_t<std::int16_t, py::array::c_style> counts_argument(const py::handle& obj, const char* name,
                                                              std::size_t sensors);
// A (N, K) boolean mask, or an empty array when obj is None.
py::array_t<bool, py::array::c_style> mask_argument(const py::handle& obj, const char* name, std::size_t frames,
                                                    std::size_t sensors);
// A 3-vector (any sequence of 3 finite numbers).
Eigen::Vector3d vector3_argument(const py::handle& obj, const char* name);
// Copies frame i of a C-contiguous (N, K, 3) field array (and its row of the (N, K) mask, nullptr: all
// valid) into `frame` (the layouts agree: column k is 3 doubles). Returns the first sensor marked valid
// whose field is not finite, or -1. Checked here, in the batch loop, so the input is read once.
std::ptrdiff_t load_frame(const double* fields, const bool* mask, std::size_t i, std::size_t k, FieldFrame& frame) noexcept;
// Raises for load_frame's finding: names fields[i, k] and how to mark missing sensors.
[[noreturn]] void non_finite_field(const char* name, std::size_t frame, std::size_t sensor);

py::array_t<double> vector_array(const Eigen::Vector3d& v);
py::array_t<double> matrix_array(const Eigen::MatrixXd& m);

// ---- Pose rows -----------------------------------------------------------------------------------------
inline constexpr std::size_t kStatusChars = 20;  // numpy U20: "hit iteration limit" is the longest

// One frame's pose, SI. Dipole quantities are NaN when the frame has no dipole estimate; the background
// ones when it has no model at all (an invalid frame), as in the CLI's pose rows (docs/cli.md).
// Trivial on purpose (no initialisers): a batch's rows are allocated uninitialised and fill_row() sets
// every field, so the output is written once.
struct PoseRow {
  std::uint64_t seq;
  double time;
  char32_t status[kStatusChars];
  double position[3], moment[3], background[3];
  double sigma_position[3], sigma_moment[3], sigma_background[3];
  double moment_magnitude, residual_rms, chi2_per_dof, fit_us;
  std::int32_t iterations, fits;
  bool ok, cold_start;
  std::uint64_t missing, rejected;
  // Simulated sources only (the fields are left out of the dtype otherwise).
  double true_position[3], true_moment[3], true_background[3], error, crb;
};

static_assert(std::is_trivial_v<PoseRow> && std::is_standard_layout_v<PoseRow>,
              "PoseRow is allocated uninitialised and described to numpy by offsetof");

// The numpy dtype of PoseRow (with or without the truth fields).
py::dtype pose_dtype(bool truth);
// n rows, uninitialised, for a batch that fills every one; pose_array() takes them over. A large buffer
// asks for transparent huge pages: a million rows are 392 MB, and faulting them in 4 KiB at a time costs
// about a tenth of a microsecond per row.
class RowBuffer {
 public:
  explicit RowBuffer(std::size_t n);
  RowBuffer(const RowBuffer&) = delete;
  RowBuffer& operator=(const RowBuffer&) = delete;
  ~RowBuffer();
  PoseRow& operator[](std::size_t i) noexcept { return rows_[i]; }
  std::size_t size() const noexcept { return size_; }
  // One more row at the end (uninitialised), for a batch of unknown length. Grows by realloc, which
  // moves a large block by remapping its pages rather than copying them.
  PoseRow& push_back() {
    if (size_ == capacity_) reallocate(capacity_ < 1024 ? 1024 : 2 * capacity_);
    return rows_[size_++];
  }
  void shrink_to_fit() { if (size_ > 0 && size_ < capacity_) reallocate(size_); }
  // Hands the memory over (free it with RowBuffer::release_memory).
  PoseRow* release() noexcept;
  static void release_memory(void* rows) noexcept;

 private:
  void reallocate(std::size_t capacity);

  PoseRow* rows_ = nullptr;
  std::size_t size_ = 0, capacity_ = 0;
};
// A numpy array of the rows that owns their memory (no copy).
py::array pose_array(RowBuffer&& rows, bool truth);

void set_status(PoseRow& row, std::string_view status) noexcept;
// From a fit result (no tracker: status is the termination).
void fill_row(PoseRow& row, const DipoleFitResult& fit, std::uint64_t seq, double time) noexcept;
// From a tracker pose (status as the CLI's column: converged, lost, magnet_absent, invalid_frame).
void fill_row(PoseRow& row, const Pose& pose, std::uint64_t seq, double time) noexcept;
// From a session frame (adds missing, rejected, fit time and the simulation's truth).
void fill_row(PoseRow& row, const SessionFrame& frame) noexcept;

// track()'s field-array path (fit.cpp): one Tracker over fields (N, K, 3), tesla.
py::array track_fields(const SensorArray& array, const py::handle& fields_obj, const py::handle& valid_obj,
                       const py::handle& time_obj, double noise_ut, double max_chi2_dof, bool predict_velocity);

// ---- Registration --------------------------------------------------------------------------------------
void register_geometry(py::module_& m);
void register_calibration(py::module_& m);
void register_fit(py::module_& m);
void register_session(py::module_& m);
void register_data(py::module_& m);

}  // namespace magtrack::py_bindings
