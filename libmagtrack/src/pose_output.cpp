#include "magtrack/pose_output.hpp"

#include <fmt/compile.h>
#include <fmt/format.h>

#include <cerrno>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <exception>
#include <iterator>
#include <utility>


namespace magtrack {

struct RowWriter::Buffer {
  fmt::memory_buffer b;
};

namespace {
constexpr std::size_t kFlushBytes = 64 * 1024;

// x (finite) in fixed notation with `decimals` (0..6) digits after the point: the integer nearest to
// x 10^decimals (halves away from zero), printed as integer digits. About 5 times faster than fmt's exact
// shortest-digit path; the last digit can differ from the exactly rounded one only when x 10^decimals is
// within one rounding error of a half. Beyond 9e15 fmt takes over.
void append_fixed(fmt::memory_buffer& b, double x, int decimals) {
  static constexpr double kScale[] = {1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6};
  static constexpr std::uint64_t kDiv[] = {1, 10, 100, 1000, 10000, 100000, 1000000};
  const double scaled = x * kScale[decimals];
  if (!(std::abs(scaled) < 9.0e15)) {
    fmt::format_to(std::back_inserter(b), "{:.{}f}", x, decimals);
    return;
  }
  const auto v = static_cast<std::uint64_t>(std::llround(std::abs(scaled)));
  if (std::signbit(x)) b.push_back('-');
  const std::uint64_t whole = v / kDiv[decimals];
  std::uint64_t frac = v % kDiv[decimals];
  fmt::format_to(std::back_inserter(b), FMT_COMPILE("{}"), whole);
  if (decimals == 0) return;
  char digits[8];
  for (int i = decimals - 1; i >= 0; --i) {
    digits[i] = static_cast<char>('0' + frac % 10);
    frac /= 10;
  }
  b.push_back('.');
  b.append(digits, digits + decimals);
}
}  // namespace

std::vector<Column> pose_columns(bool no_timing, bool truth) {
  std::vector<Column> c{
      {"time_s", ".6f"},      {"seq", ".0f"},         {"x_mm", ".4f"},        {"y_mm", ".4f"},
      {"z_mm", ".4f"},        {"mx", ".6e"},          {"my", ".6e"},          {"mz", ".6e"},
      {"m_abs", ".6e"},       {"theta_deg", ".3f"},   {"phi_deg", ".3f"},     {"b0x_uT", ".4f"},
      {"b0y_uT", ".4f"},      {"b0z_uT", ".4f"},      {"residual_uT", ".4f"}, {"chi2_dof", ".4f"},
      {"sx_mm", ".5f"},       {"sy_mm", ".5f"},       {"sz_mm", ".5f"},       {"status", ""},
      {"missing", ".0f"},     {"rejected", ".0f"},
  };
  if (!no_timing) c.push_back({"fit_us", ".1f"});
  if (truth) {
    for (const char* n : {"true_x_mm", "true_y_mm", "true_z_mm"}) c.push_back({n, ".4f"});
    for (const char* n : {"true_mx", "true_my", "true_mz"}) c.push_back({n, ".6e"});
    for (const char* n : {"true_b0x_uT", "true_b0y_uT", "true_b0z_uT"}) c.push_back({n, ".4f"});
    c.push_back({"err_mm", ".5f"});
    c.push_back({"crb_mm", ".5f"});
  }
  return c;
}

std::vector<Column> motion_columns(bool truth) {
  std::vector<Column> c;
  for (const char* n : {"fit_x_mm", "fit_y_mm", "fit_z_mm"}) c.push_back({n, ".4f"});
  for (const char* n : {"vx_mm_s", "vy_mm_s", "vz_mm_s"}) c.push_back({n, ".3f"});
  if (truth) c.push_back({"filter_err_mm", ".5f"});
  return c;
}

namespace {
std::vector<Column> all_pose_columns(bool no_timing, bool truth, bool motion) {
  std::vector<Column> c = pose_columns(no_timing, truth);
  if (motion)
    for (Column& m : motion_columns(truth)) c.push_back(std::move(m));
  return c;
}
}  // namespace

std::vector<Column> stream_columns(std::size_t sensors, bool field) {
  std::vector<Column> c{{"time_s", ".6f"}, {"seq", ".0f"}};
  for (std::size_t k = 0; k < sensors; ++k)
    for (const char* axis : {"x", "y", "z"})
      c.push_back(field ? Column{fmt::format("b{}{}_uT", axis, k), ".4f"} : Column{fmt::format("{}{}", axis, k), ".0f"});
  c.push_back({"missing", ".0f"});
  c.push_back({"rejected", ".0f"});
  return c;
}

RowWriter::RowWriter(std::FILE* out, OutputFormat format, std::vector<Column> columns)
    : out_(out), format_(format), columns_(std::move(columns)), buffer_(std::make_unique<Buffer>()) {
  for (const Column& c : columns_) {
    const std::string& s = c.spec;
    Kind k = Kind::kOther;
    if (s.empty()) k = Kind::kText;
    else if (s == ".0f") k = Kind::kF0;
    else if (s == ".1f") k = Kind::kF1;
    else if (s == ".3f") k = Kind::kF3;
    else if (s == ".4f") k = Kind::kF4;
    else if (s == ".5f") k = Kind::kF5;
    else if (s == ".6f") k = Kind::kF6;
    else if (s == ".6e") k = Kind::kE6;
    kinds_.push_back(k);
    formats_.push_back("{:" + s + "}");
    keys_.push_back("\"" + c.name + "\":");
  }
  if (format_ == OutputFormat::kCsv) {
    std::string line;
    for (std::size_t i = 0; i < columns_.size(); ++i) {
      if (i != 0) line += ',';
      line += columns_[i].name;
    }
    line += '\n';
    std::fwrite(line.data(), 1, line.size(), out_);
  }
  buffer_->b.reserve(kFlushBytes + 4096);
}

RowWriter::~RowWriter() { write_pending(); }

void RowWriter::write(std::span<const double> values, std::string_view status) {
  write(values, std::span<const std::string_view>(&status, 1));
}

void RowWriter::write(std::span<const double> values, std::span<const std::string_view> texts) {
  auto it = std::back_inserter(buffer_->b);
  const bool csv = format_ == OutputFormat::kCsv;
  if (!csv) buffer_->b.push_back('{');
  std::size_t v = 0;
  std::size_t t = 0;
  for (std::size_t i = 0; i < columns_.size(); ++i) {
    if (i != 0) buffer_->b.push_back(',');
    if (!csv) buffer_->b.append(std::string_view(keys_[i]));
    if (kinds_[i] == Kind::kText) {
      const std::string_view text = t < texts.size() ? texts[t] : std::string_view{};
      ++t;
      if (!csv) buffer_->b.push_back('"');
      buffer_->b.append(text);
      if (!csv) buffer_->b.push_back('"');
      continue;
    }
    const double x = v < values.size() ? values[v] : std::nan("");
    ++v;
    if (!std::isfinite(x)) {
      buffer_->b.append(csv ? std::string_view("nan") : std::string_view("null"));
      continue;
    }
    switch (kinds_[i]) {
      case Kind::kF0: append_fixed(buffer_->b, x, 0); break;
      case Kind::kF1: append_fixed(buffer_->b, x, 1); break;
      case Kind::kF3: append_fixed(buffer_->b, x, 3); break;
      case Kind::kF4: append_fixed(buffer_->b, x, 4); break;
      case Kind::kF5: append_fixed(buffer_->b, x, 5); break;
      case Kind::kF6: append_fixed(buffer_->b, x, 6); break;
      case Kind::kE6: fmt::format_to(it, FMT_COMPILE("{:.6e}"), x); break;
      default: fmt::format_to(it, fmt::runtime(formats_[i]), x); break;
    }
  }
  if (!csv) buffer_->b.push_back('}');
  buffer_->b.push_back('\n');
  ++rows_;
  if (buffer_->b.size() >= kFlushBytes) write_pending();
}

void RowWriter::write_pending() {
  if (buffer_->b.size() != 0) std::fwrite(buffer_->b.data(), 1, buffer_->b.size(), out_);
  buffer_->b.clear();
}

void RowWriter::flush() {
  write_pending();
  std::fflush(out_);
}


const char* status_name(TrackStatus s) noexcept {
  switch (s) {
    case TrackStatus::kTracking:
    case TrackStatus::kReacquired: return "converged";
    case TrackStatus::kLost: return "lost";
    case TrackStatus::kMagnetAbsent: return "magnet_absent";
    case TrackStatus::kInvalidFrame: return "invalid_frame";
  }
  return "unknown";
}

PoseRowWriter::PoseRowWriter(std::FILE* out, OutputFormat format, bool no_timing, bool truth, int motion_lag)
    : writer_(out, format, all_pose_columns(no_timing, truth, motion_lag >= 0)),
      no_timing_(no_timing),
      truth_(truth),
      motion_lag_(motion_lag) {
  motion_at_ = pose_columns(no_timing, truth).size() - 1;  // the text column "status" takes no value
  if (motion_lag > 0) held_.resize(static_cast<std::size_t>(motion_lag) + 1);
}

std::size_t PoseRowWriter::fill(const SessionFrame& f, Values& values) const noexcept {
  constexpr double kRadToDeg = 57.29577951308232;
  const Pose& pose = *f.pose;
  const bool have_model = pose.status != TrackStatus::kInvalidFrame;
  const bool have_pose = pose.fit.num_dipoles >= 1 && have_model;
  const DipoleFitResult& r = pose.fit;
  const DipoleEstimate& d = r.dipoles[0];
  const double nan = std::nan("");
  std::size_t n = 0;
  auto put = [&](double x) { values[n++] = x; };
  auto v = [&](double x) { put(have_pose ? x : nan); };   // dipole quantities
  auto w = [&](double x) { put(have_model ? x : nan); };  // background model quantities
  put(f.time_s);
  put(static_cast<double>(f.raw->sequence));
  for (int i = 0; i < 3; ++i) v(d.position(i) * 1e3);
  for (int i = 0; i < 3; ++i) v(d.moment(i));
  v(d.moment_magnitude);
  v(d.polar * kRadToDeg);
  v(d.azimuth * kRadToDeg);
  for (int i = 0; i < 3; ++i) w(r.background(i) * 1e6);
  w(r.residual_rms * 1e6);
  w(r.chi2_per_dof);
  for (int i = 0; i < 3; ++i) v(d.sigma_position(i) * 1e3);
  put(static_cast<double>(f.missing_before));
  put(static_cast<double>(f.rejected_before));
  if (!no_timing_) put(f.fit_us);
  if (truth_) {
    const bool have_truth = f.truth != nullptr && !f.truth->dipoles.empty();
    const Dipole* t = have_truth ? &f.truth->dipoles[0] : nullptr;
    for (int i = 0; i < 3; ++i) put(t != nullptr ? t->position(i) * 1e3 : nan);
    for (int i = 0; i < 3; ++i) put(t != nullptr ? t->moment(i) : nan);
    for (int i = 0; i < 3; ++i) put(have_truth ? f.truth->background(i) * 1e6 : nan);
    put(f.error_mm);
    put(f.crb_mm);
  }
  if (motion_lag_ >= 0) {
    for (int i = 0; i < 7; ++i) put(nan);
    if (!truth_) --n;
  }
  return n;
}

void PoseRowWriter::apply(const MotionEstimate& e, Values& values) const noexcept {
  constexpr double kRadToDeg = 57.29577951308232;
  const double nan = std::nan("");
  for (int i = 0; i < 3; ++i) values[motion_at_ + static_cast<std::size_t>(i)] = values[2 + static_cast<std::size_t>(i)];
  if (!e.valid) {
    for (int i = 0; i < 3; ++i) values[motion_at_ + 3 + static_cast<std::size_t>(i)] = nan;
    if (truth_) values[motion_at_ + 6] = nan;
    return;
  }
  for (int i = 0; i < 3; ++i) {
    const auto u = static_cast<std::size_t>(i);
    values[2 + u] = e.position(i) * 1e3;
    values[5 + u] = e.moment(i);
    values[16 + u] = e.sigma_position(i) * 1e3;
    values[motion_at_ + 3 + u] = e.velocity(i) * 1e3;
  }
  const double mn = e.moment.norm();
  values[8] = mn;
  values[9] = mn > 0 ? std::acos(std::clamp(e.moment.z() / mn, -1.0, 1.0)) * kRadToDeg : nan;
  values[10] = std::atan2(e.moment.y(), e.moment.x()) * kRadToDeg;
  if (truth_) {
    // true_x_mm .. true_z_mm follow the timing column.
    const std::size_t t = 21 + (no_timing_ ? 0u : 1u);
    double e2 = 0.0;
    for (std::size_t i = 0; i < 3; ++i) e2 += std::pow(values[2 + i] - values[t + i], 2);
    values[motion_at_ + 6] = std::sqrt(e2);
  }
}

void PoseRowWriter::write(const SessionFrame& f) noexcept {
  if (motion_lag_ <= 0) {
    const std::size_t n = fill(f, values_);
    if (motion_lag_ == 0) apply(f.pose->motion, values_);
    writer_.write(std::span<const double>(values_.data(), n), status_name(f.pose->status));
    return;
  }
  // Smoother: hold this row; the smoother's estimate of the oldest held row is now final.
  if (count_ == held_.size()) emit_oldest(&f.pose->smoothed);
  Held& h = held_[(head_ + count_) % held_.size()];
  h.count = fill(f, h.values);
  h.sequence = f.raw->sequence;
  h.status = status_name(f.pose->status);
  ++count_;
  if (count_ == held_.size()) emit_oldest(&f.pose->smoothed);
}

void PoseRowWriter::emit_oldest(const MotionEstimate* smoothed) noexcept {
  if (count_ == 0) return;
  Held& h = held_[head_];
  const MotionEstimate none;
  apply(smoothed != nullptr && smoothed->valid && smoothed->sequence == h.sequence ? *smoothed : none, h.values);
  writer_.write(std::span<const double>(h.values.data(), h.count), h.status);
  head_ = (head_ + 1) % held_.size();
  --count_;
}

void PoseRowWriter::finish(MotionFilter* filter) noexcept {
  if (motion_lag_ <= 0) return;
  MotionEstimate e;
  while (count_ > 0) {
    bool have = false;
    // The filter's remaining estimates come oldest first; skip any older than the oldest held row.
    while (filter != nullptr && (have = filter->finish(&e)) && e.sequence < held_[head_].sequence) {
    }
    emit_oldest(have ? &e : nullptr);
  }
}

}  // namespace magtrack
