// SensorArray, Calibration, calibrate() and simulate_calibration().
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include <magtrack/calibration.hpp>
#include <magtrack/calibration_file.hpp>
#include <magtrack/geometry.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/sim_device.hpp>

#include "common.hpp"

namespace magtrack::py_bindings {
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

SensorArray array_from_numpy(const py::handle& positions, const py::handle& orientations, const py::handle& ids,
                             const std::string& name) {
  auto p = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(positions);
  if (!p || p.ndim() != 2 || p.shape(1) != 3)
    invalid("positions: expected shape (K, 3) (metres)" + (p ? ", got " + shape_text(p) : std::string()));
  const auto k = static_cast<std::size_t>(p.shape(0));
  SensorArray a;
  a.name = name;
  a.sensors.resize(k);
  for (std::size_t i = 0; i < k; ++i) {
    a.sensors[i].id = static_cast<int>(i);
    a.sensors[i].position = Eigen::Vector3d(p.at(i, 0), p.at(i, 1), p.at(i, 2));
  }
  if (!orientations.is_none()) {
    auto o = py::array_t<double, py::array::c_style | py::array::forcecast>::ensure(orientations);
    if (!o || o.ndim() != 3 || o.shape(0) != static_cast<py::ssize_t>(k) || o.shape(1) != 3 || o.shape(2) != 3)
      invalid("orientations: expected shape (" + std::to_string(k) + ", 3, 3)" + (o ? ", got " + shape_text(o) : std::string()));
    for (std::size_t i = 0; i < k; ++i)
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) a.sensors[i].orientation(r, c) = o.at(i, r, c);
  }
  if (!ids.is_none()) {
    const auto v = ids.cast<std::vector<int>>();
    if (v.size() != k) invalid("ids: expected " + std::to_string(k) + " ids, got " + std::to_string(v.size()));
    for (std::size_t i = 0; i < k; ++i) a.sensors[i].id = v[i];
  }
  a.validate();
  return a;
}

py::array_t<double> positions_of(const SensorArray& a) {
  py::array_t<double> out({static_cast<py::ssize_t>(a.size()), py::ssize_t{3}});
  auto w = out.mutable_unchecked<2>();
  for (py::ssize_t i = 0; i < w.shape(0); ++i)
    for (py::ssize_t c = 0; c < 3; ++c) w(i, c) = a.sensors[static_cast<std::size_t>(i)].position(c);
  return out;
}

template <class Get>
py::array_t<double> matrices(std::size_t n, Get get) {
  py::array_t<double> out({static_cast<py::ssize_t>(n), py::ssize_t{3}, py::ssize_t{3}});
  auto w = out.mutable_unchecked<3>();
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Matrix3d m = get(i);
    for (py::ssize_t r = 0; r < 3; ++r)
      for (py::ssize_t c = 0; c < 3; ++c) w(static_cast<py::ssize_t>(i), r, c) = m(r, c);
  }
  return out;
}

template <class Get>
py::array_t<double> vectors(std::size_t n, Get get) {
  py::array_t<double> out({static_cast<py::ssize_t>(n), py::ssize_t{3}});
  auto w = out.mutable_unchecked<2>();
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d v = get(i);
    for (py::ssize_t c = 0; c < 3; ++c) w(static_cast<py::ssize_t>(i), c) = v(c);
  }
  return out;
}

// counts (N, K, 3) -> fields (N, K, 3) in tesla, NaN where the calibration marks a reading invalid.
py::array_t<double> apply_calibration(const Calibration& cal, const py::handle& counts_obj, const py::handle& saturated_obj) {
  const std::size_t k = cal.size();
  auto counts = counts_argument(counts_obj, "counts", k);
  const auto n = static_cast<std::size_t>(counts.shape(0));
  py::array_t<std::uint8_t, py::array::c_style> saturated;
  if (!saturated_obj.is_none()) {
    saturated = py::array_t<std::uint8_t, py::array::c_style | py::array::forcecast>::ensure(saturated_obj);
    if (!saturated || saturated.ndim() != 2 || saturated.shape(0) != static_cast<py::ssize_t>(n) ||
        saturated.shape(1) != static_cast<py::ssize_t>(k))
      invalid("saturated: expected shape (" + std::to_string(n) + ", " + std::to_string(k) + ") (frames, sensors)" +
              (saturated ? ", got " + shape_text(saturated) : std::string()));
  }
  py::array_t<double> out({static_cast<py::ssize_t>(n), static_cast<py::ssize_t>(k), py::ssize_t{3}});
  const std::int16_t* in = counts.data();
  // (A default-constructed array_t is an empty array, not None: test the argument itself.)
  const std::uint8_t* sat = saturated_obj.is_none() ? nullptr : saturated.data();
  double* dst = out.mutable_data();
  {
    py::gil_scoped_release release;
    FieldFrame frame(k);
    for (std::size_t i = 0; i < n; ++i) {
      const std::span<const std::uint8_t> flags = sat != nullptr ? std::span<const std::uint8_t>(sat + i * k, k)
                                                                 : std::span<const std::uint8_t>();
      cal.apply(std::span<const std::int16_t>(in + 3 * k * i, 3 * k), frame, flags);
      double* row = dst + 3 * k * i;
      std::memcpy(row, frame.field.data(), 3 * k * sizeof(double));
      for (std::size_t s = 0; s < k; ++s)
        if (frame.valid[s] == 0) row[3 * s] = row[3 * s + 1] = row[3 * s + 2] = kNan;
    }
  }
  return out;
}

// The readings (N, K, 3) as a CalibrationSet.
CalibrationSet calibration_set(const py::handle& counts_obj, const py::handle& ids, double lsb_per_ut, double full_scale_ut,
                               double temperature_c) {
  py::array a = py::array::ensure(counts_obj);
  if (!a || a.ndim() != 3 || a.shape(2) != 3)
    invalid("counts: expected shape (N, K, 3) (readings, sensors, xyz)" + (a ? ", got " + shape_text(a) : std::string()));
  const auto k = static_cast<std::size_t>(a.shape(1));
  auto counts = counts_argument(a, "counts", k);
  CalibrationSet set(k);
  set.counts.assign(counts.data(), counts.data() + counts.size());
  set.lsb_per_ut = lsb_per_ut;
  set.full_scale_ut = full_scale_ut;
  set.temperature_c = temperature_c;
  if (!ids.is_none()) {
    set.ids = ids.cast<std::vector<int>>();
    if (set.ids.size() != k) invalid("ids: expected " + std::to_string(k) + " ids (one per column), got " + std::to_string(set.ids.size()));
  }
  return set;
}

Calibration run_calibrate(const py::handle& counts, const py::handle& field_ut, const std::optional<SensorArray>& array,
                          const py::handle& ids, double lsb_per_ut, double full_scale_ut, double temperature_c,
                          const std::string& residual, const std::string& loss) {
  CalibrationSet set = calibration_set(counts, ids, lsb_per_ut, full_scale_ut, temperature_c);
  CalibrationOptions options;
  if (!field_ut.is_none()) options.field_magnitude_ut = field_ut.cast<double>();
  if (residual == "algebraic") options.residual = CalibrationResidual::kAlgebraic;
  else if (residual == "geometric") options.residual = CalibrationResidual::kGeometric;
  else invalid("residual: expected 'algebraic' or 'geometric', got '" + residual + "'");
  if (loss == "none") options.loss = RobustLoss::kNone;
  else if (loss == "huber") options.loss = RobustLoss::kHuber;
  else if (loss == "cauchy") options.loss = RobustLoss::kCauchy;
  else invalid("loss: expected 'none', 'huber' or 'cauchy', got '" + loss + "'");
  if (array) options = options_for_array(*array, set, options);
  py::gil_scoped_release release;
  return calibrate(set, options);
}

}  // namespace

void register_geometry(py::module_& m) {
  py::class_<SensorArray>(m, "SensorArray", "Where each 3-axis sensor sits (m) and how it is turned, array frame.")
      .def(py::init(&array_from_numpy), py::arg("positions"), py::arg("orientations") = py::none(),
           py::arg("ids") = py::none(), py::arg("name") = "",
           "An array from positions (K, 3) m, orientations (K, 3, 3) (sensor axes -> array frame; default "
           "identity) and ids (default 0..K-1). Validated.")
      .def_static(
          "load",
          [](const std::string& path) {
            require_file(path, "sensor array file");
            return SensorArray::load(path);
          },
          py::arg("path"), "Reads a sensor array JSON file (docs/geometry.md).")
      .def_static("from_json", &SensorArray::from_json, py::arg("text"))
      .def_static("paper", &SensorArray::paper_3_plus_5, "The paper's prototype: 3 sensors at z = 0, 5 at z = 16 mm.")
      .def("to_json", &SensorArray::to_json)
      .def("save",
           [](const SensorArray& a, const std::string& path, bool overwrite) {
             a.save(path, overwrite ? Overwrite::kReplace : Overwrite::kRefuse);
           },
           py::arg("path"), py::kw_only(), py::arg("overwrite") = false,
           "Writes the JSON file (whole, then renamed into place); an existing file only with overwrite=True.")
      .def_readwrite("name", &SensorArray::name)
      .def_property_readonly("positions", &positions_of, "(K, 3) sensor positions, m")
      .def_property_readonly(
          "orientations",
          [](const SensorArray& a) { return matrices(a.size(), [&](std::size_t i) { return a.sensors[i].orientation; }); },
          "(K, 3, 3) rotations, sensor axes -> array frame")
      .def_property_readonly("ids",
                             [](const SensorArray& a) {
                               std::vector<int> ids;
                               for (const auto& s : a.sensors) ids.push_back(s.id);
                               return py::array_t<int>(static_cast<py::ssize_t>(ids.size()), ids.data());
                             })
      .def("index_of", &SensorArray::index_of, py::arg("id"))
      .def("__len__", &SensorArray::size)
      .def("__eq__", [](const SensorArray& a, const SensorArray& b) { return a.to_json() == b.to_json(); })
      .def("__repr__", [](const SensorArray& a) {
        return "<magtrack.SensorArray '" + a.name + "', " + std::to_string(a.size()) + " sensors>";
      });
}

void register_calibration(py::module_& m) {
  py::class_<Calibration>(m, "Calibration", "Per sensor: B_k = F R_k T_k (V_k - O_k) (paper Eqs. 2, 3), tesla.")
      .def_static(
          "load",
          [](const std::string& path) {
            require_file(path, "calibration file");
            return load_calibration(path);
          },
          py::arg("path"), "Reads a calibration JSON file (docs/calibration.md).")
      .def_static("from_json", &calibration_from_json, py::arg("text"))
      .def_static("nominal", &nominal_calibration, py::arg("array"), py::arg("lsb_per_ut") = 6.6,
                  py::arg("full_scale_ut") = 500.0,
                  "The datasheet sensitivity, zero offsets and the array's nominal orientations.")
      .def_static(
          "simulated",
          [](std::uint64_t seed, const std::optional<SensorArray>& array) {
            return sim::exact_calibration(
                sim::SyntheticArray::with_random_errors(array ? *array : SensorArray::paper_3_plus_5(), seed));
          },
          py::arg("seed") = 1, py::arg("array") = py::none(),
          "The exact calibration of the simulated device with this seed (what 'sim:SEED' names).")
      .def("apply", &apply_calibration, py::arg("counts"), py::arg("saturated") = py::none(),
           "Raw counts (N, K, 3) -> field (N, K, 3), tesla, output frame; NaN for invalid readings (rejected "
           "sensor, saturated). The GIL is released.")
      .def("to_json", &calibration_to_json)
      .def("save",
           [](const Calibration& c, const std::string& path, bool overwrite) {
             save_calibration(c, path, overwrite ? Overwrite::kReplace : Overwrite::kRefuse);
           },
           py::arg("path"), py::kw_only(), py::arg("overwrite") = false,
           "Writes the calibration file (docs/calibration.md); an existing file only with overwrite=True.")
      .def_property_readonly("ids",
                             [](const Calibration& c) {
                               return py::array_t<int>(static_cast<py::ssize_t>(c.ids.size()), c.ids.data());
                             })
      .def_property_readonly("offsets",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].offset; });
                             }, "(K, 3) offsets O, counts")
      .def_property_readonly("T",
                             [](const Calibration& c) {
                               return matrices(c.size(), [&](std::size_t i) { return c.sensors[i].T; });
                             }, "(K, 3, 3) lower-triangular T, tesla per count")
      .def_property_readonly("R",
                             [](const Calibration& c) {
                               return matrices(c.size(), [&](std::size_t i) { return c.sensors[i].R; });
                             }, "(K, 3, 3) rotations onto sensor 0")
      .def_property_readonly("gains",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].gain; });
                             })
      .def_property_readonly("sigma_offsets_ut",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].sigma_offset_ut; });
                             }, "(K, 3) 1-sigma standard errors of the offsets, uT (NaN: not fitted)")
      .def_property_readonly("sigma_gains",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].sigma_gain; });
                             }, "(K, 3) 1-sigma standard errors of the gains (relative)")
      .def_property_readonly("sigma_non_orthogonality_deg",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].sigma_non_orthogonality_deg; });
                             }, "(K, 3) 1-sigma standard errors of the non-orthogonality angles, deg")
      .def_property_readonly("sigma_rotation_deg",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].sigma_rotation_deg; });
                             }, "(K, 3) 1-sigma rotation errors about each sensor's axes, deg (0 for sensor 0)")
      .def_property_readonly("gain_drift_per_c",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].gain_drift_per_c; });
                             }, "(K, 3) relative gain drift per degC (0 unless temperature_compensated)")
      .def_property_readonly("offset_drift_ut_per_c",
                             [](const Calibration& c) {
                               return vectors(c.size(), [&](std::size_t i) { return c.sensors[i].offset_drift_ut_per_c; });
                             }, "(K, 3) offset drift, uT per degC, sensor axes (0 unless temperature_compensated)")
      .def_readonly("temperature_compensated", &Calibration::temperature_compensated)
      .def_readonly("temperature_min_c", &Calibration::temperature_min_c)
      .def_readonly("temperature_max_c", &Calibration::temperature_max_c)
      .def_readonly("guidance", &Calibration::guidance)
      .def_property_readonly("sensor_accepted",
                             [](const Calibration& c) {
                               std::vector<std::uint8_t> v;
                               for (const auto& s : c.sensors) v.push_back(s.accepted ? 1 : 0);
                               py::array_t<bool> out(static_cast<py::ssize_t>(v.size()));
                               for (std::size_t i = 0; i < v.size(); ++i) out.mutable_data()[i] = v[i] != 0;
                               return out;
                             })
      .def_property_readonly("reference_orientation",
                             [](const Calibration& c) { return matrix_array(c.reference_orientation); })
      .def_readonly("accepted", &Calibration::accepted)
      .def_readonly("reasons", &Calibration::reasons)
      .def_readonly("summary", &Calibration::summary)
      .def_readonly("field_magnitude_ut", &Calibration::field_magnitude_ut)
      .def_readonly("lsb_per_ut", &Calibration::lsb_per_ut)
      .def_readonly("full_scale_ut", &Calibration::full_scale_ut)
      .def_readonly("temperature_c", &Calibration::temperature_c)
      .def_readonly("readings", &Calibration::readings)
      .def_readwrite("device_serial", &Calibration::device_serial)
      .def_readwrite("date", &Calibration::date)
      .def("__len__", &Calibration::size)
      .def("__repr__", [](const Calibration& c) {
        return "<magtrack.Calibration " + std::to_string(c.size()) + " sensors, " +
               (c.accepted ? "accepted" : "not accepted") + ">";
      });

  m.def("calibrate", &run_calibrate, py::arg("counts"), py::arg("field_ut") = py::none(), py::arg("array") = py::none(),
        py::arg("ids") = py::none(), py::arg("lsb_per_ut") = 6.6, py::arg("full_scale_ut") = 500.0,
        py::arg("temperature_c") = kNan, py::arg("residual") = "algebraic", py::arg("loss") = "none",
        "Calibrates from readings (N, K, 3) taken while the array turns in a homogeneous field of field_ut "
        "(None: arbitrary scale). With `array`, the nominal orientations gate the mountings and the output is "
        "in the array frame. Returns a Calibration (.accepted, .reasons, .summary). The GIL is released.");

  m.def(
      "simulate_calibration",
      [](std::size_t readings, std::uint64_t seed, const std::optional<SensorArray>& array, double temperature_c) {
        const sim::SyntheticArray synthetic =
            sim::SyntheticArray::with_random_errors(array ? *array : SensorArray::paper_3_plus_5(), seed);
        CalibrationSet set;
        {
          py::gil_scoped_release release;
          set = sim::attitude_calibration_set(synthetic, readings, seed, temperature_c);
        }
        py::array_t<std::int16_t> counts(
            {static_cast<py::ssize_t>(set.readings()), static_cast<py::ssize_t>(set.num_sensors), py::ssize_t{3}});
        std::memcpy(counts.mutable_data(), set.counts.data(), set.counts.size() * sizeof(std::int16_t));
        py::dict out;
        out["counts"] = counts;
        out["field_ut"] = sim::kDefaultEarthField.norm() * 1e6;
        out["calibration"] = sim::exact_calibration(synthetic);
        out["array"] = synthetic.geometry;
        out["lsb_per_ut"] = set.lsb_per_ut;
        out["temperature_c"] = set.temperature_c;
        return out;
      },
      py::arg("readings") = 2000, py::arg("seed") = 1, py::arg("array") = py::none(),
      py::arg("temperature_c") = sim::kReferenceTemperatureC,
      "A calibration acquisition of the simulated device with this seed: the board turned to `readings` "
      "random attitudes in the default earth field. Returns a dict: counts (N, K, 3) int16, field_ut, the "
      "exact calibration, the array, lsb_per_ut, temperature_c.");
}

}  // namespace magtrack::py_bindings
