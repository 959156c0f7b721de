// fit() (batch warm-started DipoleFit), the field-array path of track() (Tracker) and cramer_rao_bound().
#include <pybind11/stl.h>

#include <cmath>
#include <cstring>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <magtrack/cold_start.hpp>
#include <magtrack/dipole_fit.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/tracker.hpp>

#include "common.hpp"

namespace magtrack::py_bindings {
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

MomentModel moment_model_of(const std::string& name) {
  if (name == "free") return MomentModel::kFree;
  if (name == "known") return MomentModel::kKnownMagnitude;
  invalid("moment: expected 'free' or 'known' (|m| = moment_magnitude), got '" + name + "'");
}

BackgroundModel background_model_of(const std::string& name) {
  if (name == "free") return BackgroundModel::kFree;
  if (name == "known") return BackgroundModel::kKnownMagnitude;
  if (name == "fixed") return BackgroundModel::kFixed;
  invalid("background: expected 'free', 'known' (|B0| = background_magnitude) or 'fixed' (B0 = background_vector), "
          "got '" + name + "'");
}

RobustLoss loss_of(const std::string& name) {
  if (name == "none") return RobustLoss::kNone;
  if (name == "huber") return RobustLoss::kHuber;
  if (name == "cauchy") return RobustLoss::kCauchy;
  invalid("loss: expected 'none', 'huber' or 'cauchy', got '" + name + "'");
}

struct FitModel {
  std::string moment = "free", background = "free";
  py::object moment_magnitude, background_magnitude, background_vector;
  double noise_ut = kDefaultNoiseUt;
  std::string loss = "none";
  bool covariance = true;
};

DipoleFitOptions fit_options(const FitModel& model) {
  DipoleFitOptions o;
  o.moment_model = moment_model_of(model.moment);
  o.background_model = background_model_of(model.background);
  if (o.moment_model == MomentModel::kKnownMagnitude) {
    if (model.moment_magnitude.is_none()) invalid("moment='known' needs moment_magnitude (A m^2)");
    o.moment_magnitude = model.moment_magnitude.cast<double>();
  }
  if (o.background_model == BackgroundModel::kKnownMagnitude) {
    if (model.background_magnitude.is_none()) invalid("background='known' needs background_magnitude (T)");
    o.background_magnitude = model.background_magnitude.cast<double>();
  }
  if (o.background_model == BackgroundModel::kFixed) {
    if (model.background_vector.is_none()) invalid("background='fixed' needs background_vector (3 numbers, T)");
    o.background_vector = vector3_argument(model.background_vector, "background_vector");
  }
  if (!(model.noise_ut > 0.0) || !std::isfinite(model.noise_ut))
    invalid("noise_ut: expected a positive number (uT per axis), got " + std::to_string(model.noise_ut));
  o.noise_sigma = model.noise_ut * 1e-6;
  o.loss = loss_of(model.loss);
  o.compute_covariance = model.covariance;
  return o;
}

// start: None, or (position, moment[, background]) in SI.
std::optional<DipoleState> start_state(const py::handle& start) {
  if (start.is_none()) return std::nullopt;
  if (!py::isinstance<py::sequence>(start) || py::isinstance<py::str>(start))
    invalid("start: expected None or (position, moment[, background]) in m, A m^2, T");
  const auto items = start.cast<py::sequence>();
  if (items.size() != 2 && items.size() != 3)
    invalid("start: expected (position, moment[, background]), got " + std::to_string(items.size()) + " items");
  DipoleState s;
  s.dipoles[0].position = vector3_argument(items[0], "start[0] (position)");
  s.dipoles[0].moment = vector3_argument(items[1], "start[1] (moment)");
  if (items.size() == 3) s.background = vector3_argument(items[2], "start[2] (background)");
  return s;
}

const double* times_argument(const py::handle& obj, std::size_t n, py::array_t<double, py::array::c_style>& holder) {
  if (obj.is_none()) return nullptr;
  holder = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(obj);
  if (!holder || holder.ndim() != 1 || holder.shape(0) != static_cast<py::ssize_t>(n))
    invalid("time: expected shape (" + std::to_string(n) + ",) (seconds per frame)" +
            (holder ? ", got " + shape_text(holder) : std::string()));
  return holder.data();
}

py::array run_fit(const SensorArray& array, const py::handle& fields_obj, const py::handle& start, const std::string& moment,
                  const std::string& background, const py::object& moment_magnitude,
                  const py::object& background_magnitude, const py::object& background_vector, double noise_ut,
                  const py::handle& valid_obj, const py::handle& time_obj, const std::string& loss, bool covariance) {
  const std::size_t k = array.size();
  auto fields = frames_argument(fields_obj, "fields", k);
  const auto n = static_cast<std::size_t>(fields.shape(0));
  auto valid = mask_argument(valid_obj, "valid", n, k);
  const bool* mask = valid.size() > 0 ? valid.data() : nullptr;
  py::array_t<double, py::array::c_style> times_holder;
  const double* times = times_argument(time_obj, n, times_holder);

  FitModel model{moment, background, moment_magnitude, background_magnitude, background_vector, noise_ut, loss, covariance};
  const DipoleFitOptions options = fit_options(model);
  std::optional<DipoleState> guess = start_state(start);
  DipoleFit fit(array, options);
  // A cold start (no `start`, or no good fit yet) searches the working volume like the tracker does.
  std::optional<ColdStart> cold;
  if (!guess) {
    TrackerOptions to;
    to.fit = options;
    cold.emplace(array, to);
  }

  RowBuffer rows(n);
  const double* src = fields.data();
  std::optional<std::pair<std::size_t, std::size_t>> bad;  // (frame, sensor) of a non-finite field
  {
    py::gil_scoped_release release;
    FieldFrame frame(k);
    DipoleFitResult result;
    for (std::size_t i = 0; i < n; ++i) {
      if (const std::ptrdiff_t s = load_frame(src, mask, i, k, frame); s >= 0) {
        bad = {i, static_cast<std::size_t>(s)};
        break;
      }
      frame.sequence = i;
      frame.time = times != nullptr ? times[i] : kNan;
      bool accepted = false;
      const bool cold_start = !guess;
      if (guess) {
        accepted = fit.fit(frame, *guess, &result);
      } else {
        accepted = cold->search(frame, &result);
      }
      if (accepted) guess = result.state();
      fill_row(rows[i], result, i, frame.time);
      rows[i].ok = accepted;
      rows[i].cold_start = cold_start;
      if (cold_start && !accepted) set_status(rows[i], "cold start failed");
    }
  }
  if (bad) non_finite_field("fields", bad->first, bad->second);
  return pose_array(std::move(rows), false);
}

py::dict bound_dict(const DipoleFitResult& b, int parameters) {
  py::dict d;
  d["sigma_position"] = vector_array(b.dipoles[0].sigma_position);
  d["sigma_moment"] = vector_array(b.dipoles[0].sigma_moment);
  d["sigma_moment_magnitude"] = b.dipoles[0].sigma_moment_magnitude;
  d["sigma_background"] = vector_array(b.sigma_background);
  d["position"] = b.dipoles[0].sigma_position.norm();
  d["covariance"] = matrix_array(b.covariance);
  d["parameters"] = parameters;
  return d;
}

py::object run_cramer_rao(const SensorArray& array, const py::handle& position, const py::handle& moment,
                          const py::handle& background, double noise_ut, const std::string& moment_model,
                          const std::string& background_model, const py::handle& valid_obj) {
  DipoleState truth;
  truth.dipoles[0].position = vector3_argument(position, "position");
  truth.dipoles[0].moment = vector3_argument(moment, "moment");
  truth.background = background.is_none() ? sim::kDefaultEarthField : vector3_argument(background, "background");
  FitModel model;
  model.moment = moment_model;
  model.background = background_model;
  model.moment_magnitude = py::float_(truth.dipoles[0].moment.norm());
  model.background_magnitude = py::float_(truth.background.norm());
  model.background_vector = vector_array(truth.background);
  model.noise_ut = noise_ut;
  const DipoleFitOptions options = fit_options(model);
  std::vector<std::uint8_t> valid;
  if (!valid_obj.is_none()) {
    auto v = mask_argument(valid_obj, "valid", 1, array.size());
    for (py::ssize_t i = 0; i < v.size(); ++i) valid.push_back(v.data()[i] ? 1 : 0);
  }
  DipoleFit fit(array, options);
  DipoleFitResult bound;
  if (!fit.cramer_rao_bound(truth, &bound, valid))
    invalid("cramer_rao_bound: the Fisher information is singular at this configuration (an unobservable pose, or "
            "too few valid sensors)");
  return bound_dict(bound, options.num_parameters());
}

}  // namespace

// The field-array path of track(): one Tracker over the frames, as a Session would run it.
py::array track_fields(const SensorArray& array, const py::handle& fields_obj, const py::handle& valid_obj,
                       const py::handle& time_obj, double noise_ut, double max_chi2_dof, bool predict_velocity) {
  const std::size_t k = array.size();
  auto fields = frames_argument(fields_obj, "fields", k);
  const auto n = static_cast<std::size_t>(fields.shape(0));
  auto valid = mask_argument(valid_obj, "valid", n, k);
  const bool* mask = valid.size() > 0 ? valid.data() : nullptr;
  py::array_t<double, py::array::c_style> times_holder;
  const double* times = times_argument(time_obj, n, times_holder);
  FitModel model;
  model.noise_ut = noise_ut;
  TrackerOptions to;
  to.fit = fit_options(model);
  to.max_chi2_per_dof = max_chi2_dof;
  to.predict_velocity = predict_velocity;
  Tracker tracker(array, to);

  RowBuffer rows(n);
  const double* src = fields.data();
  std::optional<std::pair<std::size_t, std::size_t>> bad;  // (frame, sensor) of a non-finite field
  {
    py::gil_scoped_release release;
    FieldFrame frame(k);
    for (std::size_t i = 0; i < n; ++i) {
      if (const std::ptrdiff_t s = load_frame(src, mask, i, k, frame); s >= 0) {
        bad = {i, static_cast<std::size_t>(s)};
        break;
      }
      frame.sequence = i;
      frame.time = times != nullptr ? times[i] : kNan;
      fill_row(rows[i], tracker.update(frame), i, frame.time);
    }
  }
  if (bad) non_finite_field("fields", bad->first, bad->second);
  return pose_array(std::move(rows), false);
}

void register_fit(py::module_& m) {
  m.def("fit", &run_fit, py::arg("array"), py::arg("fields"), py::arg("start") = py::none(), py::arg("moment") = "free",
        py::arg("background") = "free", py::arg("moment_magnitude") = py::none(),
        py::arg("background_magnitude") = py::none(), py::arg("background_vector") = py::none(),
        py::arg("noise_ut") = kDefaultNoiseUt, py::arg("valid") = py::none(), py::arg("time") = py::none(),
        py::arg("loss") = "none", py::arg("covariance") = true,
        "Fits one dipole and the background to every frame of fields (N, K, 3), tesla, each fit started from "
        "the previous converged one (the first from `start`, or a cold start over the tracker's working "
        "volume). Returns a structured array, one row per frame. The GIL is released.");
  m.def("cramer_rao_bound", &run_cramer_rao, py::arg("array"), py::arg("position"), py::arg("moment"),
        py::arg("background") = py::none(), py::arg("noise_ut") = kDefaultNoiseUt, py::arg("moment_model") = "free",
        py::arg("background_model") = "free", py::arg("valid") = py::none(),
        "The Cramer-Rao bound of the dipole fit at this truth (m, A m^2, T; background None: the default "
        "earth field) with white noise noise_ut per axis: a dict of 1-sigma figures and the covariance.");
}

}  // namespace magtrack::py_bindings
