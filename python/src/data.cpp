// simulate(), Recording (read, write), decode() and encode(): data as numpy arrays.
#include <pybind11/stl.h>

#include <cmath>
#include <cstring>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <magtrack/calibration_file.hpp>
#include <magtrack/frame_decoder.hpp>
#include <magtrack/recording.hpp>
#include <magtrack/session.hpp>
#include <magtrack/sim.hpp>
#include <magtrack/sim_device.hpp>
#include <magtrack/version.hpp>
#include <magtrack/wire.hpp>

#include "common.hpp"

namespace magtrack::py_bindings {
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

template <class T>
py::array_t<T> owned_array(std::vector<T>&& data, std::vector<py::ssize_t> shape) {
  auto* owned = new std::vector<T>(std::move(data));
  py::capsule free_data(owned, [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>(shape, owned->data(), free_data);
}

// Bool arrays from bytes (0/1): numpy bool is one byte.
py::array_t<bool> bool_array(const std::vector<std::uint8_t>& flags, std::vector<py::ssize_t> shape) {
  py::array_t<bool> out(shape);
  bool* dst = out.mutable_data();
  for (std::size_t i = 0; i < flags.size(); ++i) dst[i] = flags[i] != 0;
  return out;
}

// What simulate() returns.
struct Simulation {
  py::object counts, saturated, fields, true_field, position, moment, background, time, seq, wire;
  SensorArray array;
  Calibration calibration;
  std::string scene;
};

Simulation run_simulate(const std::string& scene, std::size_t frames, std::uint64_t seed, double noise_ut, double rate_hz,
                        const std::optional<SensorArray>& array_arg, double temperature_c, bool keep_wire) {
  if (!(rate_hz > 0.0) || !std::isfinite(rate_hz)) invalid("rate_hz: expected a positive number");
  if (!(noise_ut >= 0.0) || !std::isfinite(noise_ut)) invalid("noise_ut: expected a number >= 0");
  const SensorArray geometry = array_arg ? *array_arg : SensorArray::paper_3_plus_5();
  sim::SimulatedWire wire(geometry, scene, seed, noise_ut, rate_hz, 0.0, temperature_c);
  const std::size_t k = geometry.size();
  std::vector<std::int16_t> counts(frames * 3 * k);
  std::vector<std::uint8_t> saturated(frames * k);
  std::vector<double> fields(frames * 3 * k), truth(frames * 3 * k), position(3 * frames), moment(3 * frames),
      background(3 * frames), time(frames);
  std::vector<std::uint64_t> seq(frames);
  std::vector<std::uint8_t> bytes;
  {
    py::gil_scoped_release release;
    for (std::size_t i = 0; i < frames; ++i) {
      const sim::SyntheticFrame f = wire.next_frame();
      std::memcpy(counts.data() + 3 * k * i, f.counts.data(), 3 * k * sizeof(std::int16_t));
      std::memcpy(saturated.data() + k * i, f.saturated.data(), k);
      std::memcpy(fields.data() + 3 * k * i, f.ideal.field.data(), 3 * k * sizeof(double));
      std::memcpy(truth.data() + 3 * k * i, f.truth.data(), 3 * k * sizeof(double));
      const Eigen::Vector3d p = f.state.dipoles.empty() ? Eigen::Vector3d::Constant(kNan) : f.state.dipoles[0].position;
      const Eigen::Vector3d m = f.state.dipoles.empty() ? Eigen::Vector3d::Constant(kNan) : f.state.dipoles[0].moment;
      for (int c = 0; c < 3; ++c) {
        position[3 * i + static_cast<std::size_t>(c)] = p(c);
        moment[3 * i + static_cast<std::size_t>(c)] = m(c);
        background[3 * i + static_cast<std::size_t>(c)] = f.state.background(c);
      }
      time[i] = f.time;
      seq[i] = f.sequence;
      // The wire bytes are kept (or dropped) as they come, so memory stays one copy of the stream.
      wire.take_chunks([&](std::span<const std::uint8_t> c) {
        if (keep_wire) bytes.insert(bytes.end(), c.begin(), c.end());
      }, i + 1 == frames);
    }
  }
  const auto n = static_cast<py::ssize_t>(frames), kk = static_cast<py::ssize_t>(k);
  Simulation s;
  s.counts = owned_array(std::move(counts), {n, kk, 3});
  s.saturated = bool_array(saturated, {n, kk});
  s.fields = owned_array(std::move(fields), {n, kk, 3});
  s.true_field = owned_array(std::move(truth), {n, kk, 3});
  s.position = owned_array(std::move(position), {n, 3});
  s.moment = owned_array(std::move(moment), {n, 3});
  s.background = owned_array(std::move(background), {n, 3});
  s.time = owned_array(std::move(time), {n});
  s.seq = owned_array(std::move(seq), {n});
  s.wire = keep_wire ? py::object(py::bytes(reinterpret_cast<const char*>(bytes.data()), bytes.size())) : py::object(py::none());
  s.array = geometry;
  s.calibration = sim::exact_calibration(wire.array_at_reference());
  s.scene = scene;
  return s;
}

// What decode() and Recording.frames() return.
struct Frames {
  py::object seq, wire_seq, time, receive_time_ns, counts;
  std::uint64_t sensor_map = 0;
  std::size_t num_sensors = 0;
  py::dict counters;
};

py::dict decoder_counters_dict(const DecoderCounters& c) {
  py::dict d;
  d["bytes_fed"] = c.bytes_fed;
  d["bytes_accepted"] = c.bytes_accepted;
  d["bytes_discarded"] = c.bytes_discarded;
  d["bytes_discarded_at_sync"] = c.bytes_discarded_at_sync;
  d["frames_accepted"] = c.frames_accepted;
  d["frames_rejected"] = c.frames_rejected();
  d["rejected_wrong_length"] = c.rejected_wrong_length;
  d["rejected_word_out_of_range"] = c.rejected_word_out_of_range;
  d["rejected_bad_check"] = c.rejected_bad_check;
  d["gaps"] = c.gaps;
  d["frames_missing"] = c.frames_missing;
  return d;
}

// Collects decoded frames into flat vectors (K fixed by the first frame).
struct FrameCollector {
  std::vector<std::uint64_t> seq, receive_ns;
  std::vector<std::uint16_t> wire_seq;
  std::vector<double> time;
  std::vector<std::int16_t> counts;
  std::size_t k = 0;
  SensorMap map = 0;
  void add(const RawFrame& f, double t) {
    if (seq.empty()) {
      k = f.num_sensors;
      map = f.sensor_map;
    }
    seq.push_back(f.sequence);
    wire_seq.push_back(f.wire_seq);
    receive_ns.push_back(f.receive_time_ns);
    time.push_back(t);
    const auto raw = f.raw();
    counts.insert(counts.end(), raw.begin(), raw.end());
  }
  Frames take(py::dict counters) {
    Frames out;
    const auto n = static_cast<py::ssize_t>(seq.size());
    out.num_sensors = k;
    out.sensor_map = map;
    out.seq = owned_array(std::move(seq), {n});
    out.wire_seq = owned_array(std::move(wire_seq), {n});
    out.receive_time_ns = owned_array(std::move(receive_ns), {n});
    out.time = owned_array(std::move(time), {n});
    out.counts = owned_array(std::move(counts), {n, static_cast<py::ssize_t>(k), 3});
    out.counters = std::move(counters);
    return out;
  }
};

Frames run_decode(const py::bytes& data, std::size_t sensors, bool aligned) {
  if (sensors > wire::kMaxSensors)
    invalid("sensors: expected 0 (infer) to " + std::to_string(wire::kMaxSensors) + ", got " + std::to_string(sensors));
  DecoderOptions o;
  o.num_sensors = sensors;
  o.aligned_start = aligned;
  FrameDecoder decoder(o);
  const std::string_view bytes = data;
  FrameCollector collect;
  {
    py::gil_scoped_release release;
    decoder.feed(
        std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size()),
        [&](const RawFrame& f) { collect.add(f, kNan); }, [](const SequenceGap&) {});
  }
  return collect.take(decoder_counters_dict(decoder.counters()));
}

py::bytes run_encode(const py::handle& counts_obj, const py::handle& seq_obj) {
  py::array a = py::array::ensure(counts_obj);
  if (!a || a.ndim() != 3 || a.shape(2) != 3)
    invalid("counts: expected shape (N, K, 3) (frames, sensors, xyz)" + (a ? ", got " + shape_text(a) : std::string()));
  const auto k = static_cast<std::size_t>(a.shape(1));
  if (k == 0 || k > wire::kMaxSensors) invalid("counts: K must be 1 to " + std::to_string(wire::kMaxSensors));
  auto counts = counts_argument(a, "counts", k);
  const auto n = static_cast<std::size_t>(counts.shape(0));
  std::vector<std::uint64_t> seq(n);
  if (seq_obj.is_none()) {
    for (std::size_t i = 0; i < n; ++i) seq[i] = i;
  } else {
    seq = seq_obj.cast<std::vector<std::uint64_t>>();
    if (seq.size() != n) invalid("seq: expected " + std::to_string(n) + " sequence numbers, got " + std::to_string(seq.size()));
  }
  std::string out(n * wire::frame_size(k), '\0');
  auto* dst = reinterpret_cast<std::uint8_t*>(out.data());
  std::size_t pos = 0;
  for (std::size_t i = 0; i < n; ++i)
    pos += wire::encode_frame(static_cast<unsigned>(seq[i] % wire::kSeqModulo), counts.data() + 3 * k * i, k, dst + pos,
                              out.size() - pos);
  return py::bytes(out.data(), pos);
}

class PyRecording {
 public:
  explicit PyRecording(const std::string& path) : path_(path) {
    require_file(path, "recording");
    RecordingReader reader(path);  // validates the header (throws naming what is wrong)
    metadata_ = reader.metadata();
  }
  py::dict metadata() const {
    py::dict d;
    d["device_id"] = metadata_.device_id;
    d["transport"] = metadata_.transport;
    d["software"] = metadata_.software;
    d["note"] = metadata_.note;
    d["starts_at_frame"] = metadata_.starts_at_frame;
    d["start_unix_ns"] = metadata_.start_unix_ns;
    d["version"] = std::to_string(metadata_.version_major) + "." + std::to_string(metadata_.version_minor);
    return d;
  }
  std::optional<SensorArray> array() const {
    if (metadata_.geometry_json.empty()) return std::nullopt;
    return SensorArray::from_json(metadata_.geometry_json);
  }
  std::optional<Calibration> calibration() const {
    if (metadata_.calibration_json.empty()) return std::nullopt;
    return calibration_from_json(metadata_.calibration_json);
  }
  // The decoded frames, as `magtrack-cli stream` sees them: a decode-only Session over rec:PATH.
  Frames frames(std::size_t num_sensors, double frame_rate_hz) {
    SessionOptions o;
    o.source = "rec:" + path_;
    o.calibrate = false;
    o.track = false;
    o.num_sensors = num_sensors;
    o.sensors_from_stream = num_sensors == 0;
    o.frame_rate_hz = frame_rate_hz;
    FrameCollector collect;
    std::string stats;
    py::dict counters;
    {
      py::gil_scoped_release release;
      Session session(o);
      while (const SessionFrame* f = session.next()) collect.add(*f->raw, f->time_s);
      if (session.end() == SessionEnd::kSourceFailed) throw Error(session.end_message(), ErrorKind::kUnavailable);
      if (session.source().reader != nullptr) stats = session.source().reader->stats().describe();
      py::gil_scoped_acquire acquire;
      counters = decoder_counters_dict(session.decoder_counters());
    }
    stats_ = stats;
    return collect.take(counters);
  }
  const std::string& stats() const { return stats_; }
  const std::string& path() const { return path_; }

  static void write(const std::string& path, const py::handle& data, const py::handle& times_obj,
                    const std::optional<SensorArray>& array, const std::optional<Calibration>& calibration,
                    const std::string& device_id, const std::string& note, bool starts_at_frame, double rate_hz,
                    bool overwrite) {
    std::vector<std::string> chunks;
    if (py::isinstance<py::bytes>(data)) chunks.push_back(data.cast<std::string>());
    else if (py::isinstance<py::sequence>(data)) chunks = data.cast<std::vector<std::string>>();
    else invalid("data: expected bytes or a list of bytes (the chunks as received)");
    std::vector<std::uint64_t> times;
    if (!times_obj.is_none()) {
      times = times_obj.cast<std::vector<std::uint64_t>>();
      if (times.size() != chunks.size())
        invalid("times_ns: expected one receive time per chunk (" + std::to_string(chunks.size()) + "), got " +
                std::to_string(times.size()));
    } else {
      // Chunks at the device's pace: chunk i received at i / rate_hz.
      if (!(rate_hz > 0.0)) invalid("rate_hz: expected a positive number");
      for (std::size_t i = 0; i < chunks.size(); ++i)
        times.push_back(static_cast<std::uint64_t>(std::llround(static_cast<double>(i) / rate_hz * 1e9)));
    }
    RecordingMetadata md;
    md.device_id = device_id;
    md.note = note;
    md.software = std::string("magtrack python ") + library_version();
    md.transport = "python";
    md.starts_at_frame = starts_at_frame;
    if (array) md.geometry_json = array->to_json();
    if (calibration) md.calibration_json = calibration_to_json(*calibration);
    py::gil_scoped_release release;
    RecordingWriterOptions options;
    options.overwrite = overwrite ? Overwrite::kReplace : Overwrite::kRefuse;
    RecordingWriter writer(path, md, options);
    for (std::size_t i = 0; i < chunks.size(); ++i)
      writer.add(std::span<const std::uint8_t>(reinterpret_cast<const std::uint8_t*>(chunks[i].data()), chunks[i].size()),
                 times[i]);
    if (!writer.close()) throw Error(path + ": " + writer.error(), ErrorKind::kUnavailable);
  }

 private:
  std::string path_;
  RecordingMetadata metadata_;
  std::string stats_;
};

}  // namespace

void register_data(py::module_& m) {
  py::class_<Simulation>(m, "Simulation", "simulate()'s output: the simulated device's readings and the truth.")
      .def_readonly("counts", &Simulation::counts, "(N, K, 3) int16 raw counts, the array's column order")
      .def_readonly("saturated", &Simulation::saturated, "(N, K) bool: a reading clipped at full scale")
      .def_readonly("fields", &Simulation::fields, "(N, K, 3) T: true field + the same noise, ideally calibrated")
      .def_readonly("true_field", &Simulation::true_field, "(N, K, 3) T: the noise-free field at the sensors")
      .def_readonly("position", &Simulation::position, "(N, 3) m, the magnet's true position")
      .def_readonly("moment", &Simulation::moment, "(N, 3) A m^2")
      .def_readonly("background", &Simulation::background, "(N, 3) T")
      .def_readonly("time", &Simulation::time, "(N,) s")
      .def_readonly("seq", &Simulation::seq, "(N,) frame numbers")
      .def_readonly("wire", &Simulation::wire, "The frames on the wire (bytes), or None")
      .def_readonly("array", &Simulation::array)
      .def_readonly("calibration", &Simulation::calibration, "The exact calibration of the simulated device")
      .def_readonly("scene", &Simulation::scene)
      .def("__len__", [](const Simulation& s) { return py::len(s.time); });

  m.def("simulate", &run_simulate, py::arg("scene") = "circle", py::arg("frames") = 1000, py::arg("seed") = 1,
        py::arg("noise_ut") = kDefaultNoiseUt, py::arg("rate_hz") = defaults::kFrameRateHz, py::arg("array") = py::none(),
        py::arg("temperature_c") = kNan, py::arg("wire") = true,
        "The simulated device (the same as Session(simulate=scene, seed=seed)): counts, fields and truth as numpy "
        "arrays. Scenes: circle, static, zsweep, rotating, fast-circle, two-magnets, three-magnets.");
  m.attr("scenes") = [] {
    py::list names;
    for (std::string_view s : sim::scene_names()) names.append(py::str(s.data(), s.size()));
    return names;
  }();

  py::class_<Frames>(m, "Frames", "Decoded frames: seq, wire_seq, time, receive_time_ns, counts (N, K, 3).")
      .def_readonly("seq", &Frames::seq, "(N,) unwrapped sequence numbers")
      .def_readonly("wire_seq", &Frames::wire_seq, "(N,) sequence numbers as sent (mod 16384)")
      .def_readonly("time", &Frames::time, "(N,) s (Recording.frames(): since the first frame; decode(): NaN)")
      .def_readonly("receive_time_ns", &Frames::receive_time_ns)
      .def_readonly("counts", &Frames::counts, "(N, K, 3) int16, the frame's column order")
      .def_readonly("sensor_map", &Frames::sensor_map, "bit i: sensor slot i is a column")
      .def_readonly("num_sensors", &Frames::num_sensors)
      .def_readonly("counters", &Frames::counters, "the decoder's counters")
      .def("__len__", [](const Frames& f) { return py::len(f.seq); });

  m.def("decode", &run_decode, py::arg("data"), py::arg("sensors") = 0, py::arg("aligned") = false,
        "Wire bytes -> Frames (sensors 0: K from the first good frame; aligned: the bytes start at a frame).");
  m.def("encode", &run_encode, py::arg("counts"), py::arg("seq") = py::none(),
        "Counts (N, K, 3) -> wire bytes (frame i gets seq[i], default i).");

  py::class_<PyRecording>(m, "Recording", "A recording file (docs/recording.md): header, geometry, calibration, frames.")
      .def(py::init<const std::string&>(), py::arg("path"))
      .def_property_readonly("metadata", &PyRecording::metadata)
      .def_property_readonly("array", &PyRecording::array, "The stored sensor array, or None")
      .def_property_readonly("calibration", &PyRecording::calibration, "The stored calibration, or None")
      .def_property_readonly("path", &PyRecording::path)
      .def("frames", &PyRecording::frames, py::arg("num_sensors") = 0, py::arg("frame_rate_hz") = 0.0,
           "The decoded frames (time: seq / frame_rate_hz when given, else the receive time since the first).")
      .def_property_readonly("stats", &PyRecording::stats, "What the reader found (after frames())")
      .def_static("write", &PyRecording::write, py::arg("path"), py::arg("data"), py::kw_only(),
                  py::arg("times_ns") = py::none(), py::arg("array") = py::none(), py::arg("calibration") = py::none(),
                  py::arg("device_id") = "", py::arg("note") = "", py::arg("starts_at_frame") = true,
                  py::arg("rate_hz") = defaults::kFrameRateHz, py::arg("overwrite") = false,
                  "Writes a recording of `data` (bytes, or a list of chunks as received, with times_ns; default "
                  "one chunk every 1 / rate_hz s) with the array and calibration in its header; an existing file only "
                  "with overwrite=True.");
}

}  // namespace magtrack::py_bindings
