// Session (context manager and iterator, GIL released while it waits, Ctrl-C stops it) and track().
#include <pybind11/stl.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <csignal>
#include <cstring>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <magtrack/error.hpp>
#include <magtrack/multi_tracker.hpp>
#include <magtrack/pose_output.hpp>
#include <magtrack/session.hpp>

#include "common.hpp"

namespace magtrack::py_bindings {

namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

// Ctrl-C while a session runs: the C++ session blocks in next() with the GIL released, where Python's
// own handler only sets a flag. So while any session is open, SIGINT goes to a handler that stops every
// open session and then calls the handler it replaced (Python's, which raises KeyboardInterrupt at the
// next bytecode); the session's caller then sees kStopped and lets Python raise.
class InterruptHub {
 public:
  static InterruptHub& instance() {
    static InterruptHub hub;
    return hub;
  }
  void add(Session* s) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto& slot : slots_) {
      Session* empty = nullptr;
      if (slot.compare_exchange_strong(empty, s)) break;
    }
    if (open_++ == 0) install();
  }
  void remove(Session* s) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto& slot : slots_) {
      Session* mine = s;
      if (slot.compare_exchange_strong(mine, nullptr)) break;
    }
    if (--open_ == 0) uninstall();
  }

 private:
  static constexpr std::size_t kSlots = 256;  // sessions open at once that Ctrl-C reaches

  static void on_sigint(int sig, siginfo_t* info, void* context) {
    InterruptHub& hub = instance();
    for (auto& slot : hub.slots_)
      if (Session* s = slot.load()) s->stop();
    const struct sigaction& prev = hub.previous_;
    if ((prev.sa_flags & SA_SIGINFO) != 0) {
      if (prev.sa_sigaction != nullptr) prev.sa_sigaction(sig, info, context);
    } else if (prev.sa_handler == SIG_DFL) {
      // No Python handler (an embedding that left SIGINT alone): do what the default would have done.
      std::signal(sig, SIG_DFL);
      std::raise(sig);
    } else if (prev.sa_handler != SIG_IGN && prev.sa_handler != nullptr) {
      prev.sa_handler(sig);
    }
  }
  void install() {
    struct sigaction action {};
    action.sa_sigaction = &InterruptHub::on_sigint;
    action.sa_flags = SA_SIGINFO | SA_ONSTACK;
    sigemptyset(&action.sa_mask);
    installed_ = sigaction(SIGINT, &action, &previous_) == 0;
  }
  void uninstall() {
    if (!installed_) return;
    // Put the previous handler back unless someone (signal.signal) replaced ours meanwhile.
    struct sigaction current {};
    if (sigaction(SIGINT, nullptr, &current) == 0 && (current.sa_flags & SA_SIGINFO) != 0 &&
        current.sa_sigaction == &InterruptHub::on_sigint)
      sigaction(SIGINT, &previous_, nullptr);
    installed_ = false;
  }

  std::mutex mutex_;
  std::array<std::atomic<Session*>, kSlots> slots_{};
  std::size_t open_ = 0;
  bool installed_ = false;
  struct sigaction previous_ {};
};

struct SessionArgs {
  py::object source, simulate;
  std::uint64_t frames = 0;
  bool frames_given = false;
  std::uint64_t seed = 1;
  double noise_ut = kDefaultNoiseUt, rate_hz = defaults::kFrameRateHz, corrupt = 0.0, temperature_c = kNan;
  py::object array, calibration;
  bool realtime = false;
  double speed = 1.0, frame_rate_hz = 0.0;
  std::size_t num_sensors = 0;
  double noise_model_ut = 0.0, max_chi2_dof = 10.0, max_duration_s = 0.0;
  bool timing = false, busy_poll = false;
  int magnets = 1;  // > 1: the MultiTracker (track --magnets N); frames come as MultiPose
};

// One identity of a several-magnet frame (SI), as the CLI's m<i>_ columns (NaN when not in the model).
struct MagnetPoseRow {
  int identity = 0;  // 1-based, the m<i>_ of the CLI's columns
  std::string status;
  bool ok = false;
  std::array<double, 3> position{kNan, kNan, kNan}, moment{kNan, kNan, kNan}, sigma_position{kNan, kNan, kNan};
  double moment_magnitude = kNan;
  std::uint64_t frames = 0;  // consecutive frames in the model
  // Simulated sources: the scene magnet matched to it (1-based, 0: none), its truth, error and joint bound.
  int truth = 0;
  std::array<double, 3> true_position{kNan, kNan, kNan}, true_moment{kNan, kNan, kNan};
  double error = kNan, crb = kNan;
};

// One frame of a several-magnet session.
struct MultiPoseRow {
  std::uint64_t seq = 0;
  double time = 0.0;
  std::string status;
  bool ok = false, cold_start = false;
  int num_magnets = 0, fits = 0;
  std::array<double, 3> background{kNan, kNan, kNan};
  double residual_rms = kNan, chi2_per_dof = kNan, fit_us = kNan;
  std::uint64_t missing = 0, rejected = 0;
  std::vector<MagnetPoseRow> magnets;  // one per identity (magnets= of the Session)
};

std::array<double, 3> array3(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

// The row of a several-magnet frame: the rules of PoseRowWriter's m<i>_ columns (no model for an
// invalid frame, no magnet quantities for an identity outside the accepted model).
MultiPoseRow multi_row(const SessionFrame& f, int identities) {
  const MultiPose& pose = *f.poses;
  MultiPoseRow r;
  r.seq = f.raw->sequence;
  r.time = f.time_s;
  r.status = status_name(pose.status);
  r.ok = pose.ok();
  r.cold_start = pose.cold_start;
  r.num_magnets = pose.num_magnets;
  r.fits = pose.fits;
  const bool have_model = pose.status != TrackStatus::kInvalidFrame;
  if (have_model) {
    r.background = array3(pose.fit.background);
    r.residual_rms = pose.fit.residual_rms;
    r.chi2_per_dof = pose.fit.chi2_per_dof;
  }
  r.fit_us = f.fit_us > 0.0 ? f.fit_us : kNan;
  r.missing = f.missing_before;
  r.rejected = f.rejected_before;
  for (int i = 0; i < identities && i < kMaxDipoles; ++i) {
    const auto iu = static_cast<std::size_t>(i);
    const MagnetTrack& m = pose.magnets[iu];
    MagnetPoseRow mr;
    mr.identity = i + 1;
    mr.status = status_name(m.status);
    mr.ok = m.ok();
    mr.frames = m.frames;
    if (m.dipole >= 0 && have_model) {
      mr.position = array3(m.estimate.position);
      mr.moment = array3(m.estimate.moment);
      mr.sigma_position = array3(m.estimate.sigma_position);
      mr.moment_magnitude = m.estimate.moment_magnitude;
    }
    const int j = f.magnet_truth[iu];
    if (f.truth != nullptr && j >= 0 && static_cast<std::size_t>(j) < f.truth->dipoles.size()) {
      mr.truth = j + 1;
      mr.true_position = array3(f.truth->dipoles[static_cast<std::size_t>(j)].position);
      mr.true_moment = array3(f.truth->dipoles[static_cast<std::size_t>(j)].moment);
      mr.error = f.magnet_error_mm[iu] * 1e-3;
      mr.crb = f.magnet_crb_mm[iu] * 1e-3;
    }
    r.magnets.push_back(std::move(mr));
  }
  return r;
}

SessionOptions session_options(const SessionArgs& a) {
  SessionOptions o;
  const bool simulated = !a.simulate.is_none();
  if (simulated && !a.source.is_none())
    invalid("give a source spec or simulate=SCENE, not both");
  if (!simulated && a.source.is_none())
    invalid("give a source spec ('rec:run.mtrec', 'usb', 'sim:--scene paper-circle', ...) or simulate='circle'");
  if (simulated) {
    SimulationOptions sim;
    sim.scene = a.simulate.cast<std::string>();
    sim.seed = a.seed;
    sim.noise_ut = a.noise_ut;
    sim.rate_hz = a.rate_hz;
    sim.corrupt = a.corrupt;
    sim.temperature_c = a.temperature_c;
    sim.frames = a.frames_given ? a.frames : 1000;
    o.simulation = sim;
  } else {
    o.source = py::str(py::module_::import("os").attr("fspath")(a.source)).cast<std::string>();
    // A file source that is not there: FileNotFoundError naming it, like open() would.
    for (const char* prefix : {"rec:", "file:"})
      if (o.source.rfind(prefix, 0) == 0) require_file(o.source.substr(std::char_traits<char>::length(prefix)), "source file");
    o.max_frames = a.frames;
    o.temperature_c = a.temperature_c;
  }
  if (!a.array.is_none()) {
    if (py::isinstance<SensorArray>(a.array)) o.array = a.array.cast<SensorArray>();
    else {
      o.array_file = py::str(py::module_::import("os").attr("fspath")(a.array)).cast<std::string>();
      require_file(o.array_file, "sensor array file");
    }
  }
  if (!a.calibration.is_none()) {
    if (py::isinstance<Calibration>(a.calibration)) o.calibration = a.calibration.cast<Calibration>();
    else {
      o.calibration_file = py::str(py::module_::import("os").attr("fspath")(a.calibration)).cast<std::string>();
      if (o.calibration_file.rfind("sim:", 0) != 0) require_file(o.calibration_file, "calibration file");
    }
  }
  o.realtime = a.realtime;
  o.speed = a.speed;
  o.frame_rate_hz = a.frame_rate_hz;
  o.num_sensors = a.num_sensors;
  o.noise_model_ut = a.noise_model_ut;
  o.max_chi2_dof = a.max_chi2_dof;
  o.max_duration_s = a.max_duration_s;
  o.fit_timing = a.timing;
  o.busy_poll = a.busy_poll;
  if (a.magnets < 1 || a.magnets > kMaxDipoles)
    invalid("magnets: expected 1.." + std::to_string(kMaxDipoles) + ", got " + std::to_string(a.magnets));
  o.magnets = a.magnets;
  return o;
}

class PySession {
 public:
  explicit PySession(const SessionArgs& args) {
    const SessionOptions options = session_options(args);
    {
      py::gil_scoped_release release;  // opening a device may wait for its answer
      session_ = std::make_unique<Session>(options);
    }
    truth_ = session_->simulated();
    magnets_ = options.magnets;
    InterruptHub::instance().add(session_.get());
  }

  int magnets() const { return magnets_; }

  // Several magnets: the next frame, or false at the end (then raises as next_row does).
  bool next_multi(MultiPoseRow& row) {
    return next_frame([&](const SessionFrame& f) { row = multi_row(f, magnets_); });
  }

  // Several magnets: up to max_frames (0: all) remaining frames as a list of MultiPose.
  py::list read_multi(std::uint64_t max_frames) {
    std::vector<MultiPoseRow> rows;
    const bool ended = read_frames(
        max_frames, [&] { return rows.size(); }, [&](const SessionFrame& f) { rows.push_back(multi_row(f, magnets_)); });
    py::list out;
    for (MultiPoseRow& r : rows) out.append(py::cast(std::move(r)));
    if (ended) raise_for_end();
    return out;
  }
  ~PySession() { close(); }

  // The next frame's row, or false at the end (then raises for a failed source or Ctrl-C).
  bool next_row(PoseRow& row) {
    return next_frame([&](const SessionFrame& f) { fill_row(row, f); });
  }

  // Up to max_frames (0: all) remaining frames as one structured array; the GIL is released throughout.
  py::array read(std::uint64_t max_frames) {
    RowBuffer rows(0);
    const bool ended = read_frames(
        max_frames, [&] { return rows.size(); }, [&](const SessionFrame& f) { fill_row(rows.push_back(), f); });
    rows.shrink_to_fit();
    py::array out = pose_array(std::move(rows), truth_);
    if (ended) raise_for_end();
    return out;
  }

  void stop() noexcept {
    if (Session* s = session_.get()) s->stop();
  }
  // From any thread: stops a next() or read() running in another, waits for it, then destroys the session.
  void close() {
    if (!session_) return;
    session_->stop();
    {
      py::gil_scoped_release release;  // next() and read() take the lock without the GIL: no deadlock
      busy_.lock();
    }
    // The GIL and the lock are held: no other thread can be inside or about to read session_.
    std::unique_ptr<Session> closing = std::move(session_);
    if (closing) InterruptHub::instance().remove(closing.get());
    busy_.unlock();
    py::gil_scoped_release release;  // a device source may take a while to stop
    closing.reset();
  }

  const Session& session() const {
    if (!session_) invalid("the session is closed");
    return *session_;
  }
  bool closed() const { return !session_; }
  bool truth() const { return truth_; }
  std::optional<std::string> end() const {
    if (!session_) return std::string("closed");
    if (session_->end() == SessionEnd::kRunning) return std::nullopt;
    return std::string(to_string(session_->end()));
  }

 private:
  // The next frame handed to take(frame) without the GIL; false at the end (after raising for a failed
  // source or Ctrl-C). One frame at a time: the lock keeps close() from another thread out.
  template <class Take>
  bool next_frame(Take&& take) {
    bool have = false;
    {
      py::gil_scoped_release release;
      std::lock_guard<std::mutex> lock(busy_);
      if (!session_) return false;
      if (const SessionFrame* f = session_->next()) {
        take(*f);
        have = true;
      }
    }
    if (!have) raise_for_end();
    return have;
  }

  // Frames handed to take(frame) without the GIL until count() reaches max_frames (0: all) or the
  // source ends; true when it has ended (the caller raises for it once its rows are built).
  template <class Count, class Take>
  bool read_frames(std::uint64_t max_frames, Count&& count, Take&& take) {
    py::gil_scoped_release release;
    std::lock_guard<std::mutex> lock(busy_);
    if (session_) {
      while (max_frames == 0 || count() < max_frames) {
        const SessionFrame* f = session_->next();
        if (f == nullptr) break;
        take(*f);
      }
    }
    return !session_ || session_->end() != SessionEnd::kRunning;
  }

  void raise_for_end() {
    if (!session_) return;
    if (session_->end() == SessionEnd::kStopped && PyErr_CheckSignals() != 0) throw py::error_already_set();
    if (session_->end() == SessionEnd::kSourceFailed && !failure_reported_) {
      failure_reported_ = true;
      throw Error(session_->end_message(), ErrorKind::kUnavailable);
    }
  }

  std::unique_ptr<Session> session_;
  std::mutex busy_;
  bool truth_ = false;
  int magnets_ = 1;
  bool failure_reported_ = false;
};

py::str status_text(const PoseRow& r) {
  std::size_t n = 0;
  while (n < kStatusChars && r.status[n] != U'\0') ++n;
  return py::reinterpret_steal<py::str>(
      PyUnicode_FromKindAndData(PyUnicode_4BYTE_KIND, r.status, static_cast<py::ssize_t>(n)));
}

py::array_t<double> three(const double* v) {
  py::array_t<double> a(3);
  std::memcpy(a.mutable_data(), v, 3 * sizeof(double));
  return a;
}

py::dict counters_of(const Session& s) {
  py::dict d;
  const SessionCounters& c = s.counters();
  d["frames"] = c.frames;
  d["excluded_readings"] = c.excluded_readings;
  d["reads"] = c.reads;
  d["empty_reads"] = c.empty_reads;
  d["fit_us_median"] = c.fit_us.count() > 0 ? c.fit_us.quantile(0.5) : kNan;
  d["fit_us_p99"] = c.fit_us.count() > 0 ? c.fit_us.quantile(0.99) : kNan;
  const DecoderCounters& dc = s.decoder_counters();
  d["bytes"] = dc.bytes_fed;
  d["frames_decoded"] = dc.frames_accepted;
  d["frames_rejected"] = dc.frames_rejected();
  d["frames_missing"] = dc.frames_missing;
  d["gaps"] = dc.gaps;
  if (const Tracker* t = s.tracker()) {
    const TrackerCounters& tc = t->counters();
    d["tracked"] = tc.tracked;
    d["reacquired"] = tc.reacquired;
    d["lost"] = tc.losses;
    d["magnet_absent"] = tc.absent;
    d["invalid"] = tc.invalid;
    d["cold_starts"] = tc.cold_starts;
  }
  return d;
}

SessionArgs args_from(py::object source, py::object simulate, py::object frames, std::uint64_t seed, double noise_ut,
                      double rate_hz, double corrupt, double temperature_c, py::object array, py::object calibration,
                      bool realtime, double speed, double frame_rate_hz, std::size_t num_sensors, double noise_model_ut,
                      double max_chi2_dof, double max_duration_s, bool timing, bool busy_poll, int magnets = 1) {
  SessionArgs a;
  a.source = std::move(source);
  a.simulate = std::move(simulate);
  a.frames_given = !frames.is_none();
  if (a.frames_given) {
    if (!py::isinstance<py::int_>(frames)) invalid("frames: expected an int (a frame count), got " + py::repr(frames).cast<std::string>());
    const auto f = frames.cast<long long>();
    if (f < 0) invalid("frames: expected a count >= 0, got " + std::to_string(f));
    a.frames = static_cast<std::uint64_t>(f);
  }
  a.seed = seed;
  a.noise_ut = noise_ut;
  a.rate_hz = rate_hz;
  a.corrupt = corrupt;
  a.temperature_c = temperature_c;
  a.array = std::move(array);
  a.calibration = std::move(calibration);
  a.realtime = realtime;
  a.speed = speed;
  a.frame_rate_hz = frame_rate_hz;
  a.num_sensors = num_sensors;
  a.noise_model_ut = noise_model_ut;
  a.max_chi2_dof = max_chi2_dof;
  a.max_duration_s = max_duration_s;
  a.timing = timing;
  a.busy_poll = busy_poll;
  a.magnets = magnets;
  return a;
}

}  // namespace

void register_session(py::module_& m) {
  py::class_<PoseRow>(m, "Pose", "One frame's pose from a Session (SI units); the same fields as a track() row.")
      .def_readonly("seq", &PoseRow::seq)
      .def_readonly("time", &PoseRow::time)
      .def_property_readonly("status", &status_text)
      .def_readonly("ok", &PoseRow::ok)
      .def_property_readonly("position", [](const PoseRow& r) { return three(r.position); })
      .def_property_readonly("moment", [](const PoseRow& r) { return three(r.moment); })
      .def_property_readonly("background", [](const PoseRow& r) { return three(r.background); })
      .def_property_readonly("sigma_position", [](const PoseRow& r) { return three(r.sigma_position); })
      .def_property_readonly("sigma_moment", [](const PoseRow& r) { return three(r.sigma_moment); })
      .def_property_readonly("sigma_background", [](const PoseRow& r) { return three(r.sigma_background); })
      .def_readonly("moment_magnitude", &PoseRow::moment_magnitude)
      .def_readonly("residual_rms", &PoseRow::residual_rms)
      .def_readonly("chi2_per_dof", &PoseRow::chi2_per_dof)
      .def_readonly("iterations", &PoseRow::iterations)
      .def_readonly("fits", &PoseRow::fits)
      .def_readonly("cold_start", &PoseRow::cold_start)
      .def_readonly("missing", &PoseRow::missing)
      .def_readonly("rejected", &PoseRow::rejected)
      .def_readonly("fit_us", &PoseRow::fit_us)
      .def_property_readonly("true_position", [](const PoseRow& r) { return three(r.true_position); })
      .def_readonly("error", &PoseRow::error)
      .def_readonly("crb", &PoseRow::crb)
      .def("__repr__", [](const PoseRow& r) {
        return "<magtrack.Pose seq " + std::to_string(r.seq) + " " + status_text(r).cast<std::string>() + " at (" +
               std::to_string(r.position[0] * 1e3) + ", " + std::to_string(r.position[1] * 1e3) + ", " +
               std::to_string(r.position[2] * 1e3) + ") mm>";
      });

  py::class_<MagnetPoseRow>(m, "MagnetPose",
                            "One magnet (identity) of a several-magnet frame, SI; the CLI's m<i>_ columns. NaN when "
                            "the magnet is not in the accepted model.")
      .def_readonly("identity", &MagnetPoseRow::identity, "1-based, kept from frame to frame")
      .def_readonly("status", &MagnetPoseRow::status)
      .def_readonly("ok", &MagnetPoseRow::ok)
      .def_property_readonly("position", [](const MagnetPoseRow& r) { return three(r.position.data()); })
      .def_property_readonly("moment", [](const MagnetPoseRow& r) { return three(r.moment.data()); })
      .def_property_readonly("sigma_position", [](const MagnetPoseRow& r) { return three(r.sigma_position.data()); })
      .def_readonly("moment_magnitude", &MagnetPoseRow::moment_magnitude)
      .def_readonly("frames", &MagnetPoseRow::frames, "consecutive frames in the accepted model")
      .def_property_readonly("truth", [](const MagnetPoseRow& r) -> py::object {
        if (r.truth > 0) return py::int_(r.truth);
        return py::none();
      }, "the simulated scene's magnet matched to it (1-based), None when none")
      .def_property_readonly("true_position", [](const MagnetPoseRow& r) { return three(r.true_position.data()); })
      .def_property_readonly("true_moment", [](const MagnetPoseRow& r) { return three(r.true_moment.data()); })
      .def_readonly("error", &MagnetPoseRow::error, "position error against the truth, m")
      .def_readonly("crb", &MagnetPoseRow::crb, "joint-fit Cramer-Rao bound of the position (norm of the sigmas), m")
      .def("__repr__", [](const MagnetPoseRow& r) {
        return "<magtrack.MagnetPose m" + std::to_string(r.identity) + " " + r.status + " at (" +
               std::to_string(r.position[0] * 1e3) + ", " + std::to_string(r.position[1] * 1e3) + ", " +
               std::to_string(r.position[2] * 1e3) + ") mm>";
      });

  py::class_<MultiPoseRow>(m, "MultiPose",
                           "One frame of a Session with magnets > 1 (SI): the accepted model and one MagnetPose per "
                           "identity; the CLI's track --magnets N row.")
      .def_readonly("seq", &MultiPoseRow::seq)
      .def_readonly("time", &MultiPoseRow::time)
      .def_readonly("status", &MultiPoseRow::status)
      .def_readonly("ok", &MultiPoseRow::ok)
      .def_readonly("cold_start", &MultiPoseRow::cold_start)
      .def_readonly("num_magnets", &MultiPoseRow::num_magnets, "magnets in the accepted model")
      .def_readonly("fits", &MultiPoseRow::fits)
      .def_property_readonly("background", [](const MultiPoseRow& r) { return three(r.background.data()); })
      .def_readonly("residual_rms", &MultiPoseRow::residual_rms)
      .def_readonly("chi2_per_dof", &MultiPoseRow::chi2_per_dof)
      .def_readonly("fit_us", &MultiPoseRow::fit_us)
      .def_readonly("missing", &MultiPoseRow::missing)
      .def_readonly("rejected", &MultiPoseRow::rejected)
      .def_readonly("magnets", &MultiPoseRow::magnets, "one MagnetPose per identity")
      .def("__repr__", [](const MultiPoseRow& r) {
        return "<magtrack.MultiPose seq " + std::to_string(r.seq) + " " + r.status + ", " +
               std::to_string(r.num_magnets) + " magnets>";
      });

  py::class_<PySession>(m, "Session",
                        "The pipeline from a source (or the in-process simulation) to poses. A context manager "
                        "and an iterator of Pose; read() takes the rest as one structured array.")
      .def(py::init([](py::object source, py::object simulate, py::object frames, std::uint64_t seed, double noise_ut,
                       double rate_hz, double corrupt, double temperature_c, py::object array, py::object calibration,
                       bool realtime, double speed, double frame_rate_hz, std::size_t num_sensors,
                       double noise_model_ut, double max_chi2_dof, double max_duration_s, bool timing, bool busy_poll,
                       int magnets) {
             return std::make_unique<PySession>(args_from(source, simulate, frames, seed, noise_ut, rate_hz, corrupt,
                                                          temperature_c, array, calibration, realtime, speed,
                                                          frame_rate_hz, num_sensors, noise_model_ut, max_chi2_dof,
                                                          max_duration_s, timing, busy_poll, magnets));
           }),
           py::arg("source") = py::none(), py::kw_only(), py::arg("simulate") = py::none(),
           py::arg("frames") = py::none(), py::arg("seed") = 1, py::arg("noise_ut") = kDefaultNoiseUt, py::arg("rate_hz") = defaults::kFrameRateHz,
           py::arg("corrupt") = 0.0, py::arg("temperature_c") = kNan, py::arg("array") = py::none(),
           py::arg("calibration") = py::none(), py::arg("realtime") = false, py::arg("speed") = 1.0,
           py::arg("frame_rate_hz") = 0.0, py::arg("num_sensors") = 0, py::arg("noise_model_ut") = 0.0,
           py::arg("max_chi2_dof") = 10.0, py::arg("max_duration_s") = 0.0, py::arg("timing") = false,
           py::arg("busy_poll") = false, py::arg("magnets") = 1)
      .def("__enter__", [](py::object self) { return self; })
      .def("__exit__", [](PySession& s, const py::args&) {
        s.close();
        return false;
      })
      .def("__iter__", [](py::object self) { return self; })
      .def("__next__",
           [](PySession& s) -> py::object {
             if (s.magnets() > 1) {
               MultiPoseRow row;
               if (!s.next_multi(row)) throw py::stop_iteration();
               return py::cast(std::move(row));
             }
             PoseRow row;
             if (!s.next_row(row)) throw py::stop_iteration();
             return py::cast(row);
           })
      .def("read",
           [](PySession& s, std::uint64_t max_frames) -> py::object {
             if (s.magnets() > 1) return s.read_multi(max_frames);
             return s.read(max_frames);
           },
           py::arg("max_frames") = 0,
           "The next max_frames (0: all remaining) poses as a structured array (magnets > 1: a list of "
           "MultiPose); the GIL is released.")
      .def_property_readonly("magnets", &PySession::magnets, "identities tracked (1: Pose frames; > 1: MultiPose)")
      .def("stop", &PySession::stop, "Ends the session at the next frame or read (any thread).")
      .def("close", &PySession::close)
      .def_property_readonly("closed", &PySession::closed)
      .def_property_readonly("end", &PySession::end, "Why it ended (None while running).")
      .def_property_readonly("end_message", [](const PySession& s) { return s.session().end_message(); })
      .def_property_readonly("counters", [](const PySession& s) { return counters_of(s.session()); })
      .def_property_readonly("array", [](const PySession& s) { return s.session().array(); })
      .def_property_readonly("array_origin", [](const PySession& s) { return s.session().array_origin(); })
      .def_property_readonly("calibration", [](const PySession& s) { return s.session().calibration(); })
      .def_property_readonly("calibration_origin", [](const PySession& s) { return s.session().calibration_origin(); })
      .def_property_readonly("nominal_calibration", [](const PySession& s) { return s.session().nominal_calibration(); })
      .def_property_readonly("simulated", &PySession::truth)
      .def_property_readonly("temperature", [](const PySession& s) { return s.session().temperature().message(); })
      .def_property_readonly("source", [](const PySession& s) { return s.session().source().spec; });

  m.def(
      "track",
      [](py::object source, py::object simulate, py::object array, py::object calibration, py::object frames,
         std::uint64_t seed, double noise_ut, double rate_hz, double corrupt, double temperature_c, double frame_rate_hz,
         std::size_t num_sensors, double noise_model_ut, double max_chi2_dof, bool timing, py::object valid,
         py::object time, bool predict_velocity) -> py::array {
        const bool spec = source.is_none() || py::isinstance<py::str>(source) ||
                          py::isinstance(source, py::module_::import("os").attr("PathLike"));
        if (!spec) {
          // A field array: the Tracker over its frames.
          if (!simulate.is_none()) invalid("track: give a field array or simulate=SCENE, not both");
          if (array.is_none() || !py::isinstance<SensorArray>(array))
            invalid("track(fields): give array= (a magtrack.SensorArray) for the field array's sensors");
          const double sigma_ut = noise_model_ut > 0.0 ? noise_model_ut : noise_ut;
          return track_fields(array.cast<SensorArray>(), source, valid, time, sigma_ut, max_chi2_dof, predict_velocity);
        }
        PySession s(args_from(source, simulate, frames, seed, noise_ut, rate_hz, corrupt, temperature_c, array,
                              calibration, false, 1.0, frame_rate_hz, num_sensors, noise_model_ut, max_chi2_dof, 0.0,
                              timing, false));
        py::array rows = s.read(0);
        s.close();
        return rows;
      },
      py::arg("source") = py::none(), py::kw_only(), py::arg("simulate") = py::none(), py::arg("array") = py::none(),
      py::arg("calibration") = py::none(), py::arg("frames") = py::none(), py::arg("seed") = 1,
      py::arg("noise_ut") = kDefaultNoiseUt, py::arg("rate_hz") = defaults::kFrameRateHz, py::arg("corrupt") = 0.0,
      py::arg("temperature_c") = kNan, py::arg("frame_rate_hz") = 0.0, py::arg("num_sensors") = 0,
      py::arg("noise_model_ut") = 0.0, py::arg("max_chi2_dof") = 10.0, py::arg("timing") = false,
      py::arg("valid") = py::none(), py::arg("time") = py::none(), py::arg("predict_velocity") = false,
      "Tracks a source spec (or simulate=SCENE) through a Session, or a field array (N, K, 3) tesla through a "
      "Tracker; returns a structured array, one row per frame. The GIL is released.");
}

}  // namespace magtrack::py_bindings
