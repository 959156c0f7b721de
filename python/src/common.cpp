#include "common.hpp"

#include <sys/mman.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstdlib>
#include <new>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <string_view>
#include <utility>

#include <magtrack/error.hpp>
#include <magtrack/pose_output.hpp>
#include <magtrack/wire.hpp>

namespace magtrack::py_bindings {
namespace {

ErrorTypes* g_errors = nullptr;

// The module's names for the library's option fields (the keyword arguments of Session, track, ...).
constexpr std::array<OptionName, 22> kPythonNames{{
    {"SimulationOptions::rate_hz", "rate_hz"},
    {"SimulationOptions::noise_ut", "noise_ut"},
    {"SimulationOptions::corrupt", "corrupt"},
    {"SimulationOptions::temperature_c", "temperature_c"},
    {"SimulationOptions::scene", "simulate"},
    {"SessionOptions::simulation", "simulate"},
    {"SessionOptions::magnets", "magnets"},
    {"SessionOptions::num_sensors", "num_sensors"},
    {"SessionOptions::speed", "speed"},
    {"SessionOptions::frame_rate_hz", "frame_rate_hz"},
    {"SessionOptions::noise_model_ut", "noise_model_ut"},
    {"SessionOptions::max_chi2_dof", "max_chi2_dof"},
    {"SessionOptions::max_duration_s", "max_duration_s"},
    {"SessionOptions::temperature_c", "temperature_c"},
    {"SessionOptions::array_file", "array"},
    {"SessionOptions::calibration_file", "calibration"},
    {"SessionOptions::realtime", "realtime"},
    {"SessionOptions::busy_poll", "busy_poll"},
    {"SourceOptions::rate_hz", "frame_rate_hz"},
    {"SourceOptions::speed", "speed"},
    {"SourceOptions::realtime", "realtime"},
    {"Overwrite::kReplace", "overwrite=True"},
}};

std::string with_python_names(std::string_view message) { return name_options(message, kPythonNames); }

py::object new_exception(const char* name, const char* doc, py::tuple bases) {
  PyObject* type = PyErr_NewExceptionWithDoc(name, doc, bases.ptr(), nullptr);
  if (type == nullptr) throw py::error_already_set();
  return py::reinterpret_steal<py::object>(type);
}

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

void put3(double* out, const Eigen::Vector3d& v) noexcept {
  out[0] = v.x();
  out[1] = v.y();
  out[2] = v.z();
}
void put3(double* out, double x) noexcept { out[0] = out[1] = out[2] = x; }

}  // namespace

const ErrorTypes& error_types() { return *g_errors; }

void register_errors(py::module_& m) {
  // Leaked on purpose: the exception types live as long as the interpreter.
  g_errors = new ErrorTypes;
  g_errors->error = new_exception("magtrack.Error", "Any error the magtrack library reports.",
                                  py::make_tuple(py::handle(PyExc_Exception)));
  g_errors->invalid_input = new_exception(
      "magtrack.InvalidInputError", "A bad argument, file, spec or array: fix the input (also a ValueError).",
      py::make_tuple(g_errors->error, py::handle(PyExc_ValueError)));
  g_errors->unavailable = new_exception(
      "magtrack.UnavailableError",
      "The input was fine but the work could not be done: a device that does not answer, an unwritable "
      "output (also a RuntimeError).",
      py::make_tuple(g_errors->error, py::handle(PyExc_RuntimeError)));
  m.attr("Error") = g_errors->error;
  m.attr("InvalidInputError") = g_errors->invalid_input;
  m.attr("UnavailableError") = g_errors->unavailable;
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const Error& e) {
      const py::object& type = e.kind() == ErrorKind::kUnavailable ? g_errors->unavailable : g_errors->invalid_input;
      PyErr_SetString(type.ptr(), with_python_names(e.what()).c_str());
    }
  });
}

void invalid(const std::string& message) { throw Error(message, ErrorKind::kInvalidInput); }

void require_file(const std::string& path, const char* what) {
  std::error_code ec;
  if (std::filesystem::exists(path, ec)) return;
  const std::string message = std::string(what) + " '" + path + "' does not exist";
  PyErr_SetObject(PyExc_FileNotFoundError,
                  py::make_tuple(ENOENT, message, path).ptr());
  throw py::error_already_set();
}

std::string shape_text(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) {
    if (i > 0) s += ", ";
    s += std::to_string(a.shape(i));
  }
  if (a.ndim() == 1) s += ",";
  return s + ")";
}

namespace {

// The array behind `obj` (lists and tuples are converted), checked for the (N, K, 3) or (K, 3) shape.
py::array shaped_frames(const py::handle& obj, const char* name, std::size_t sensors) {
  if (obj.is_none()) invalid(std::string(name) + ": expected an array of shape (N, " + std::to_string(sensors) + ", 3), got None");
  py::array a = py::array::ensure(obj);
  if (!a) invalid(std::string(name) + ": expected a numpy array of shape (N, " + std::to_string(sensors) + ", 3)");
  const bool single = a.ndim() == 2;
  const py::ssize_t k_axis = single ? 0 : 1;
  if ((a.ndim() != 3 && !single) || a.shape(k_axis) != static_cast<py::ssize_t>(sensors) || a.shape(k_axis + 1) != 3)
    invalid(std::string(name) + ": expected shape (N, " + std::to_string(sensors) + ", 3) (frames, sensors, xyz) for " +
            std::to_string(sensors) + " sensors, got " + shape_text(a));
  return a;
}

char dtype_kind(const py::array& a) { return a.dtype().kind(); }

}  // namespace

py::array_t<double, py::array::c_style> frames_argument(const py::handle& obj, const char* name, std::size_t sensors) {
  py::array a = shaped_frames(obj, name, sensors);
  const char kind = dtype_kind(a);
  if (kind != 'f' && kind != 'i' && kind != 'u')
    invalid(std::string(name) + ": expected real numbers (tesla), got dtype " + py::str(a.dtype()).cast<std::string>());
  auto out = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!out) throw py::error_already_set();
  if (out.ndim() == 2) out = out.reshape({py::ssize_t{1}, out.shape(0), out.shape(1)});
  return out;
}

py::array_t<std::int16_t, py::array::c_style> counts_argument(const py::handle& obj, const char* name,
                                                              std::size_t sensors) {
  py::array a = shaped_frames(obj, name, sensors);
  const char kind = dtype_kind(a);
  if (kind != 'i' && kind != 'u')
    invalid(std::string(name) + ": expected integer counts, got dtype " + py::str(a.dtype()).cast<std::string>());
  // Range check before the narrowing cast: a count outside 14 bits is no sensor reading.
  auto wide = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!wide) throw py::error_already_set();
  const std::int64_t* v = wide.data();
  const auto n = static_cast<std::size_t>(wide.size());
  for (std::size_t i = 0; i < n; ++i) {
    if (v[i] < wire::kReadingMin || v[i] > wire::kReadingMax) {
      const std::size_t per_frame = 3 * sensors;
      invalid(std::string(name) + "[" + std::to_string(i / per_frame) + ", " + std::to_string(i % per_frame / 3) + ", " +
              std::to_string(i % 3) + "] = " + std::to_string(v[i]) + ": outside the 14-bit count range [" +
              std::to_string(wire::kReadingMin) + ", " + std::to_string(wire::kReadingMax) + "]");
    }
  }
  auto out = py::array_t<std::int16_t, py::array::c_style | py::array::forcecast>::ensure(wide);
  if (!out) throw py::error_already_set();
  if (out.ndim() == 2) out = out.reshape({py::ssize_t{1}, out.shape(0), out.shape(1)});
  return out;
}

py::array_t<bool, py::array::c_style> mask_argument(const py::handle& obj, const char* name, std::size_t frames,
                                                    std::size_t sensors) {
  if (obj.is_none()) return py::array_t<bool, py::array::c_style>(0);
  py::array a = py::array::ensure(obj);
  if (!a) invalid(std::string(name) + ": expected a boolean array of shape (N, K)");
  if (dtype_kind(a) != 'b')
    invalid(std::string(name) + ": expected dtype bool, got " + py::str(a.dtype()).cast<std::string>());
  if (a.ndim() == 1 && frames == 1) a = a.reshape({py::ssize_t{1}, a.shape(0)});
  if (a.ndim() != 2 || a.shape(0) != static_cast<py::ssize_t>(frames) || a.shape(1) != static_cast<py::ssize_t>(sensors))
    invalid(std::string(name) + ": expected shape (" + std::to_string(frames) + ", " + std::to_string(sensors) +
            ") (frames, sensors), got " + shape_text(a));
  auto out = py::array_t<bool, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!out) throw py::error_already_set();
  return out;
}

Eigen::Vector3d vector3_argument(const py::handle& obj, const char* name) {
  if (obj.is_none()) invalid(std::string(name) + ": expected 3 numbers, got None");
  py::array a = py::array::ensure(obj);
  if (!a || a.size() != 3 || (a.ndim() != 1 && a.ndim() != 2))
    invalid(std::string(name) + ": expected 3 numbers" + (a ? ", got shape " + shape_text(a) : std::string()));
  const char kind = dtype_kind(a);
  if (kind != 'f' && kind != 'i' && kind != 'u')
    invalid(std::string(name) + ": expected real numbers, got dtype " + py::str(a.dtype()).cast<std::string>());
  auto d = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(a);
  const Eigen::Vector3d v(d.data()[0], d.data()[1], d.data()[2]);
  if (!v.allFinite()) invalid(std::string(name) + ": not finite");
  return v;
}

std::ptrdiff_t load_frame(const double* fields, const bool* mask, std::size_t i, std::size_t k, FieldFrame& frame) noexcept {
  const double* src = fields + 3 * k * i;
  std::memcpy(frame.field.data(), src, 3 * k * sizeof(double));
  std::ptrdiff_t bad = -1;
  for (std::size_t s = 0; s < k; ++s) {
    const bool valid = mask == nullptr || mask[i * k + s];
    frame.valid[s] = valid ? 1 : 0;
    if (valid && bad < 0 && !(std::isfinite(src[3 * s]) && std::isfinite(src[3 * s + 1]) && std::isfinite(src[3 * s + 2])))
      bad = static_cast<std::ptrdiff_t>(s);
  }
  return bad;
}

void non_finite_field(const char* name, std::size_t frame, std::size_t sensor) {
  invalid(std::string(name) + "[" + std::to_string(frame) + ", " + std::to_string(sensor) +
          "] is not finite; mark missing sensors with valid= (an (N, K) bool array), e.g. "
          "valid=numpy.isfinite(fields).all(axis=2)");
}

py::array_t<double> vector_array(const Eigen::Vector3d& v) {
  py::array_t<double> a(3);
  std::memcpy(a.mutable_data(), v.data(), 3 * sizeof(double));
  return a;
}

py::array_t<double> matrix_array(const Eigen::MatrixXd& m) {
  py::array_t<double> a({m.rows(), m.cols()});
  auto w = a.mutable_unchecked<2>();
  for (Eigen::Index r = 0; r < m.rows(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c) w(r, c) = m(r, c);
  return a;
}

// ---- Pose rows -----------------------------------------------------------------------------------------

namespace {

py::dtype make_pose_dtype(bool truth) {
  py::list names, formats, offsets;
  auto add = [&](const char* name, const char* format, std::size_t offset) {
    names.append(name);
    formats.append(format);
    offsets.append(offset);
  };
  add("seq", "u8", offsetof(PoseRow, seq));
  add("time", "f8", offsetof(PoseRow, time));
  add("status", "U20", offsetof(PoseRow, status));
  add("ok", "?", offsetof(PoseRow, ok));
  add("position", "(3,)f8", offsetof(PoseRow, position));
  add("moment", "(3,)f8", offsetof(PoseRow, moment));
  add("background", "(3,)f8", offsetof(PoseRow, background));
  add("sigma_position", "(3,)f8", offsetof(PoseRow, sigma_position));
  add("sigma_moment", "(3,)f8", offsetof(PoseRow, sigma_moment));
  add("sigma_background", "(3,)f8", offsetof(PoseRow, sigma_background));
  add("moment_magnitude", "f8", offsetof(PoseRow, moment_magnitude));
  add("residual_rms", "f8", offsetof(PoseRow, residual_rms));
  add("chi2_per_dof", "f8", offsetof(PoseRow, chi2_per_dof));
  add("iterations", "i4", offsetof(PoseRow, iterations));
  add("fits", "i4", offsetof(PoseRow, fits));
  add("cold_start", "?", offsetof(PoseRow, cold_start));
  add("missing", "u8", offsetof(PoseRow, missing));
  add("rejected", "u8", offsetof(PoseRow, rejected));
  add("fit_us", "f8", offsetof(PoseRow, fit_us));
  if (truth) {
    add("true_position", "(3,)f8", offsetof(PoseRow, true_position));
    add("true_moment", "(3,)f8", offsetof(PoseRow, true_moment));
    add("true_background", "(3,)f8", offsetof(PoseRow, true_background));
    add("error", "f8", offsetof(PoseRow, error));
    add("crb", "f8", offsetof(PoseRow, crb));
  }
  py::dict spec;
  spec["names"] = names;
  spec["formats"] = formats;
  spec["offsets"] = offsets;
  spec["itemsize"] = sizeof(PoseRow);
  return py::dtype::from_args(spec);
}

}  // namespace

py::dtype pose_dtype(bool truth) {
  // Made once per process (a small batch call should not pay for building a dtype); leaked on purpose,
  // as Python objects must not be destroyed after the interpreter has finalised.
  static auto* const with_truth = new py::dtype(make_pose_dtype(true));
  static auto* const without_truth = new py::dtype(make_pose_dtype(false));
  return truth ? *with_truth : *without_truth;
}

RowBuffer::RowBuffer(std::size_t n) : size_(n), capacity_(n) {
  constexpr std::size_t kHugePage = std::size_t{2} << 20;
  const std::size_t bytes = std::max<std::size_t>(n, 1) * sizeof(PoseRow);
  if (bytes >= kHugePage) {
    const std::size_t rounded = (bytes + kHugePage - 1) / kHugePage * kHugePage;
    void* p = std::aligned_alloc(kHugePage, rounded);
    if (p != nullptr) madvise(p, rounded, MADV_HUGEPAGE);  // a hint: without it, ordinary pages
    rows_ = static_cast<PoseRow*>(p);
  } else {
    rows_ = static_cast<PoseRow*>(std::malloc(bytes));
  }
  if (rows_ == nullptr) throw std::bad_alloc();
}

RowBuffer::~RowBuffer() { release_memory(rows_); }

void RowBuffer::reallocate(std::size_t capacity) {
  void* p = std::realloc(rows_, std::max<std::size_t>(capacity, 1) * sizeof(PoseRow));
  if (p == nullptr) throw std::bad_alloc();
  rows_ = static_cast<PoseRow*>(p);
  capacity_ = capacity;
}

PoseRow* RowBuffer::release() noexcept {
  PoseRow* p = rows_;
  rows_ = nullptr;
  return p;
}

void RowBuffer::release_memory(void* rows) noexcept { std::free(rows); }

py::array pose_array(RowBuffer&& buffer, bool truth) {
  const auto n = static_cast<py::ssize_t>(buffer.size());
  PoseRow* data = buffer.release();
  py::capsule free_rows(data, &RowBuffer::release_memory);
  return py::array(pose_dtype(truth), {n}, {static_cast<py::ssize_t>(sizeof(PoseRow))}, data, free_rows);
}

void set_status(PoseRow& row, std::string_view status) noexcept {
  std::size_t i = 0;
  for (; i < status.size() && i < kStatusChars; ++i) row.status[i] = static_cast<char32_t>(status[i]);
  for (; i < kStatusChars; ++i) row.status[i] = U'\0';
}

namespace {

// have_pose: a dipole estimate exists; have_model: the background (and chi2) do.
void fill_fit(PoseRow& row, const DipoleFitResult& r, bool have_pose, bool have_model) noexcept {
  const DipoleEstimate& d = r.dipoles[0];
  if (have_pose) {
    put3(row.position, d.position);
    put3(row.moment, d.moment);
    put3(row.sigma_position, d.sigma_position);
    put3(row.sigma_moment, d.sigma_moment);
    row.moment_magnitude = d.moment_magnitude;
  } else {
    put3(row.position, kNan);
    put3(row.moment, kNan);
    put3(row.sigma_position, kNan);
    put3(row.sigma_moment, kNan);
    row.moment_magnitude = kNan;
  }
  if (have_model) {
    put3(row.background, r.background);
    put3(row.sigma_background, r.sigma_background);
    row.residual_rms = r.residual_rms;
    row.chi2_per_dof = r.chi2_per_dof;
  } else {
    put3(row.background, kNan);
    put3(row.sigma_background, kNan);
    row.residual_rms = kNan;
    row.chi2_per_dof = kNan;
  }
  row.iterations = r.iterations;
}

void clear_truth(PoseRow& row) noexcept {
  put3(row.true_position, kNan);
  put3(row.true_moment, kNan);
  put3(row.true_background, kNan);
  row.error = kNan;
  row.crb = kNan;
}

}  // namespace

void fill_row(PoseRow& row, const DipoleFitResult& fit, std::uint64_t seq, double time) noexcept {
  row.seq = seq;
  row.time = time;
  set_status(row, to_string(fit.termination));
  row.ok = fit.ok();
  // A fit that refused its input has no estimate; any other (converged or not) reports where it stopped.
  const bool have = fit.termination != FitTermination::kInvalidInput && fit.termination != FitTermination::kNonFiniteInput;
  fill_fit(row, fit, have && fit.num_dipoles >= 1, have);
  row.fits = 1;
  row.cold_start = false;
  row.missing = row.rejected = 0;
  row.fit_us = kNan;
  clear_truth(row);
}

void fill_row(PoseRow& row, const Pose& pose, std::uint64_t seq, double time) noexcept {
  row.seq = seq;
  row.time = time;
  set_status(row, status_name(pose.status));
  row.ok = pose.ok();
  // The CLI's rule (PoseRowWriter): no model for an invalid frame, no dipole without a fitted one.
  const bool have_model = pose.status != TrackStatus::kInvalidFrame;
  fill_fit(row, pose.fit, have_model && pose.fit.num_dipoles >= 1, have_model);
  row.fits = pose.fits;
  row.cold_start = pose.cold_start;
  row.missing = row.rejected = 0;
  row.fit_us = kNan;
  clear_truth(row);
}

void fill_row(PoseRow& row, const SessionFrame& f) noexcept {
  fill_row(row, *f.pose, f.raw->sequence, f.time_s);
  row.missing = f.missing_before;
  row.rejected = f.rejected_before;
  row.fit_us = f.fit_us > 0.0 ? f.fit_us : kNan;
  if (f.truth != nullptr && !f.truth->dipoles.empty()) {
    put3(row.true_position, f.truth->dipoles[0].position);
    put3(row.true_moment, f.truth->dipoles[0].moment);
    put3(row.true_background, f.truth->background);
  }
  row.error = f.error_mm * 1e-3;
  row.crb = f.crb_mm * 1e-3;
}

}  // namespace magtrack::py_bindings
