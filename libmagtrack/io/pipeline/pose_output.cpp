#include "magtrack/pose_output.hpp"

#include <fmt/compile.h>
#include <fmt/format.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <exception>
#include <iterator>
#include <limits>
#include <utility>


namespace magtrack {

struct RowWriter::Buffer {
  fmt::memory_buffer b;
};

namespace {
constexpr std::size_t kFlushBytes = 64 * 1024;
// The most one number column can print: "-" and 309 integer digits of a .0f column near DBL_MAX, or a
// .6f one's 316 characters ("nan", "null" and the exponent form are shorter).
constexpr std::size_t kMaxNumberChars = 320;
// JSON keys ("name":) up to this long are copied as one fixed-size block.
constexpr std::size_t kKeyCopyBytes = 32;

// The numbers are printed by hand into a buffer sized beforehand (one size check per row, none per
// character): integers two digits at a time, fixed and exponent forms from one rounded integer.
constexpr char kDigitPairs[] =
    "00010203040506070809101112131415161718192021222324252627282930313233343536373839404142434445464748495051525354"
    "555657585960616263646566676869707172737475767778798081828384858687888990919293949596979899";

// The decimal digits of v (1..20).
unsigned decimal_digits(std::uint64_t v) noexcept {
  static constexpr std::uint64_t kPow10[] = {1ull,
                                             10ull,
                                             100ull,
                                             1000ull,
                                             10000ull,
                                             100000ull,
                                             1000000ull,
                                             10000000ull,
                                             100000000ull,
                                             1000000000ull,
                                             10000000000ull,
                                             100000000000ull,
                                             1000000000000ull,
                                             10000000000000ull,
                                             100000000000000ull,
                                             1000000000000000ull,
                                             10000000000000000ull,
                                             100000000000000000ull,
                                             1000000000000000000ull,
                                             10000000000000000000ull};
  unsigned n = 1;
  while (n < 20 && v >= kPow10[n]) ++n;
  return n;
}

// v in decimal, written in place from its last digit (no copy through a scratch buffer: that copy's
// library call was a tenth of the row's time); returns the end.
char* put_unsigned(char* p, std::uint64_t v) noexcept {
  char* const end = p + decimal_digits(v);
  char* q = end;
  while (v >= 100) {
    const std::size_t i = static_cast<std::size_t>(v % 100) * 2;
    v /= 100;
    q -= 2;
    q[0] = kDigitPairs[i];
    q[1] = kDigitPairs[i + 1];
  }
  if (v >= 10) {
    const std::size_t i = static_cast<std::size_t>(v) * 2;
    q -= 2;
    q[0] = kDigitPairs[i];
    q[1] = kDigitPairs[i + 1];
  } else {
    *--q = static_cast<char>('0' + v);
  }
  return end;
}

// Exactly kN digits of v (v < 10^kN <= 10^6, leading zeros kept), written at p, two at a time from the
// end; returns the end.
template <int kN>
char* put_digits(char* p, std::uint32_t v) noexcept {
  char* const end = p + kN;
  char* q = end;
  for (int i = 0; i < kN / 2; ++i) {
    const std::size_t d = static_cast<std::size_t>(v % 100) * 2;
    v /= 100;
    q -= 2;
    q[0] = kDigitPairs[d];
    q[1] = kDigitPairs[d + 1];
  }
  if constexpr (kN % 2 != 0) *--q = static_cast<char>('0' + v);
  return end;
}

// What fmt would print, for the rare numbers the fast paths leave to it.
template <typename... Args>
char* put_fmt(char* p, fmt::format_string<Args...> f, Args&&... args) {
  return fmt::format_to_n(p, kMaxNumberChars, f, std::forward<Args>(args)...).out;
}

// x (finite) in fixed notation with `decimals` (0..6) digits after the point: the integer nearest to
// |x| 10^decimals (halves away from zero), printed as integer digits. About 5 times faster than fmt's
// exact path; the last digit can differ from the exactly rounded one only when x 10^decimals is within
// one rounding error of a half (the CSV has always been printed so). Beyond 9e15 fmt takes over.
template <int kDecimals>
char* put_fixed(char* p, double x) noexcept {
  // Constants per instance: the divisions below become multiplications.
  constexpr double kScale = kDecimals == 0 ? 1.0 : kDecimals == 1 ? 10.0 : kDecimals == 3 ? 1e3 : kDecimals == 4 ? 1e4
                          : kDecimals == 5 ? 1e5 : 1e6;
  constexpr std::uint64_t kDiv = kDecimals == 0 ? 1 : kDecimals == 1 ? 10 : kDecimals == 3 ? 1000 : kDecimals == 4 ? 10000
                               : kDecimals == 5 ? 100000 : 1000000;
  static_assert(kDecimals == 0 || kDecimals == 1 || (kDecimals >= 3 && kDecimals <= 6), "the columns' decimals");
  const double scaled = x * kScale;
  const double a = std::abs(scaled);
  if (!(a < 9.0e15)) return put_fmt(p, "{:.{}f}", x, kDecimals);
  // llround(a) without the library call: a < 2^53, so floor(a) and a - floor(a) are exact.
  const double whole_part = std::floor(a);
  const auto v = static_cast<std::uint64_t>(whole_part) + (a - whole_part >= 0.5 ? 1u : 0u);
  if (std::signbit(x)) *p++ = '-';
  p = put_unsigned(p, v / kDiv);
  if constexpr (kDecimals == 0) {
    return p;
  } else {
    *p++ = '.';
    return put_digits<kDecimals>(p, static_cast<std::uint32_t>(v % kDiv));
  }
}

// x (finite) as fmt's "{:.6e}" prints it, byte for byte: d.dddddde+XX. |x| scaled by an exact power of
// ten into [1e6, 1e7) with one rounding (half an ulp, < 1e-9), then rounded to an integer; a value
// within 1e-7 of a half (where that rounding could decide), zero, and magnitudes outside
// [1e-15, 1e28] go to fmt, which rounds exactly (tests/unit/pose_output_test.cpp checks them against it).
char* put_exp6(char* p, double x) noexcept {
  static constexpr double kPow10[] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
                                      1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};
  const double a = std::abs(x);
  if (!(a >= 1e-15 && a <= 1e28)) return put_fmt(p, "{:.6e}", x);
  // frexp's exponent (a = m 2^e2, m in [0.5, 1)) read from the bits: a is normal here (>= 1e-15), and
  // this saves frexp's library call.
  const int e2 = static_cast<int>((std::bit_cast<std::uint64_t>(a) >> 52) & 0x7FFu) - 1022;
  int e = static_cast<int>(std::floor((e2 - 1) * 0.30102999566398120));  // the decade, or one below it
  double scaled = 0.0;
  for (int attempt = 0; attempt < 3; ++attempt) {
    const int k = 6 - e;  // in -22..21 for this range
    scaled = k >= 0 ? a * kPow10[k] : a / kPow10[-k];
    // At a decade's edge the rounding decides the exponent too: fmt's.
    if (std::abs(scaled - 9999999.5) < 1e-6 || std::abs(scaled - 999999.5) < 1e-6) return put_fmt(p, "{:.6e}", x);
    if (scaled > 9999999.5) ++e;
    else if (scaled < 999999.5) --e;
    else break;
  }
  const double t = std::floor(scaled);
  const double f = scaled - t;
  if (!(t >= 999999.0 && t <= 9999999.0) || std::abs(f - 0.5) < 1e-7) return put_fmt(p, "{:.6e}", x);
  const auto r = static_cast<std::uint64_t>(t) + (f > 0.5 ? 1u : 0u);  // in [1e6, 1e7)
  if (std::signbit(x)) *p++ = '-';
  *p++ = static_cast<char>('0' + r / 1000000);
  *p++ = '.';
  p = put_digits<6>(p, static_cast<std::uint32_t>(r % 1000000));
  *p++ = 'e';
  *p++ = e < 0 ? '-' : '+';
  const auto ae = static_cast<std::size_t>(e < 0 ? -e : e);  // < 100 here
  *p++ = kDigitPairs[2 * ae];
  *p++ = kDigitPairs[2 * ae + 1];
  return p;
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

std::vector<Column> multi_pose_columns(int magnets, bool no_timing, bool truth) {
  if (magnets <= 1) return pose_columns(no_timing, truth);
  std::vector<Column> c{{"time_s", ".6f"}, {"seq", ".0f"}};
  static constexpr const char* kMagnet[][2] = {
      {"x_mm", ".4f"},      {"y_mm", ".4f"},    {"z_mm", ".4f"},    {"mx", ".6e"},    {"my", ".6e"},
      {"mz", ".6e"},        {"m_abs", ".6e"},   {"theta_deg", ".3f"}, {"phi_deg", ".3f"}, {"sx_mm", ".5f"},
      {"sy_mm", ".5f"},     {"sz_mm", ".5f"},   {"status", ""}};
  for (int i = 1; i <= magnets; ++i)
    for (const auto& [name, spec] : kMagnet) c.push_back({fmt::format("m{}_{}", i, name), spec});
  for (const char* n : {"b0x_uT", "b0y_uT", "b0z_uT", "residual_uT", "chi2_dof"}) c.push_back({n, ".4f"});
  c.push_back({"magnets", ".0f"});
  c.push_back({"status", ""});
  c.push_back({"missing", ".0f"});
  c.push_back({"rejected", ".0f"});
  if (!no_timing) c.push_back({"fit_us", ".1f"});
  if (truth) {
    static constexpr const char* kTruth[][2] = {{"truth", ".0f"},   {"true_x_mm", ".4f"}, {"true_y_mm", ".4f"},
                                                {"true_z_mm", ".4f"}, {"true_mx", ".6e"},   {"true_my", ".6e"},
                                                {"true_mz", ".6e"},   {"err_mm", ".5f"},    {"crb_mm", ".5f"}};
    for (int i = 1; i <= magnets; ++i)
      for (const auto& [name, spec] : kTruth) c.push_back({fmt::format("m{}_{}", i, name), spec});
    for (const char* n : {"true_b0x_uT", "true_b0y_uT", "true_b0z_uT"}) c.push_back({n, ".4f"});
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
    // A short key is stored padded to kKeyCopyBytes and copied whole (one fixed-size move, no library
    // call); the row's room covers the padding.
    std::string key = "\"" + c.name + "\":";
    const std::size_t key_room = std::max(key.size(), kKeyCopyBytes);
    key.resize(key_room, '\0');
    keys_.push_back(std::move(key));
    max_row_bytes_ += key_room + 1 + (k == Kind::kText ? 2 : kMaxNumberChars);
  }
  max_row_bytes_ += 3;  // braces and newline
  line_ = std::make_unique<Buffer>();
  if (out_ == nullptr) return;
  if (format_ == OutputFormat::kCsv) {
    std::string line;
    for (std::size_t i = 0; i < columns_.size(); ++i) {
      if (i != 0) line += ',';
      line += columns_[i].name;
    }
    line += '\n';
    std::fwrite(line.data(), 1, line.size(), out_);
  }
  buffer_->b.reserve(kFlushBytes + max_row_bytes_ + 4096);
}

RowWriter::~RowWriter() { write_pending(); }

void RowWriter::write(std::span<const double> values, std::string_view status) {
  write(values, std::span<const std::string_view>(&status, 1));
}

void RowWriter::write(std::span<const double> values, std::span<const std::string_view> texts) {
  append_row(*buffer_, values, texts);
  ++rows_;
  if (buffer_->b.size() >= kFlushBytes) write_pending();
}

std::string_view RowWriter::format_row(std::span<const double> values, std::span<const std::string_view> texts) {
  line_->b.clear();
  append_row(*line_, values, texts);
  return {line_->b.data(), line_->b.size()};
}

void RowWriter::append_row(Buffer& to, std::span<const double> values, std::span<const std::string_view> texts) {
  fmt::memory_buffer& b = to.b;
  std::size_t text_bytes = 0;
  for (const std::string_view t : texts) text_bytes += t.size();
  // Room for the longest row these columns and texts can make; grows the buffer only the first time.
  const std::size_t start = b.size();
  b.resize(start + max_row_bytes_ + 2 * text_bytes);
  char* const first = b.data() + start;
  char* p = first;
  const bool csv = format_ == OutputFormat::kCsv;
  if (!csv) *p++ = '{';
  std::size_t v = 0;
  std::size_t t = 0;
  for (std::size_t i = 0; i < columns_.size(); ++i) {
    if (i != 0) *p++ = ',';
    if (!csv) {
      const std::size_t key_size = columns_[i].name.size() + 3;  // "name":
      if (key_size <= kKeyCopyBytes) std::memcpy(p, keys_[i].data(), kKeyCopyBytes);
      else std::memcpy(p, keys_[i].data(), key_size);
      p += key_size;
    }
    if (kinds_[i] == Kind::kText) {
      const std::string_view text = t < texts.size() ? texts[t] : std::string_view{};
      ++t;
      if (!csv) *p++ = '"';
      std::memcpy(p, text.data(), text.size());
      p += text.size();
      if (!csv) *p++ = '"';
      continue;
    }
    const double x = v < values.size() ? values[v] : std::nan("");
    ++v;
    if (!std::isfinite(x)) {
      const std::string_view none = csv ? std::string_view("nan") : std::string_view("null");
      std::memcpy(p, none.data(), none.size());
      p += none.size();
      continue;
    }
    switch (kinds_[i]) {
      case Kind::kF0: p = put_fixed<0>(p, x); break;
      case Kind::kF1: p = put_fixed<1>(p, x); break;
      case Kind::kF3: p = put_fixed<3>(p, x); break;
      case Kind::kF4: p = put_fixed<4>(p, x); break;
      case Kind::kF5: p = put_fixed<5>(p, x); break;
      case Kind::kF6: p = put_fixed<6>(p, x); break;
      case Kind::kE6: p = put_exp6(p, x); break;
      default: p = fmt::format_to_n(p, kMaxNumberChars, fmt::runtime(formats_[i]), x).out; break;
    }
  }
  if (!csv) *p++ = '}';
  *p++ = '\n';
  b.resize(start + static_cast<std::size_t>(p - first));
}

void RowWriter::write_pending() {
  if (buffer_->b.size() != 0 && out_ != nullptr) std::fwrite(buffer_->b.data(), 1, buffer_->b.size(), out_);
  buffer_->b.clear();
}

void RowWriter::flush() {
  write_pending();
  if (out_ != nullptr) std::fflush(out_);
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

PoseRowWriter::PoseRowWriter(std::FILE* out, OutputFormat format, bool no_timing, bool truth, int magnets, int motion_lag)
    : writer_(out, format,
              magnets > 1 ? multi_pose_columns(magnets, no_timing, truth) : all_pose_columns(no_timing, truth, motion_lag >= 0)),
      no_timing_(no_timing),
      truth_(truth),
      magnets_(std::max(1, std::min(magnets, kMaxDipoles))),
      // The motion filter runs with one magnet only (the Session refuses it with several).
      motion_lag_(magnets_ > 1 ? -1 : motion_lag) {
  motion_at_ = pose_columns(no_timing, truth).size() - 1;  // the text column "status" takes no value
  if (motion_lag_ > 0) held_.resize(static_cast<std::size_t>(motion_lag_) + 1);
}

namespace {
// Appends the numbers of one frame's columns to a row of several magnets' columns, for the rows
// (PoseRowWriter) and the live stream (MultiPoseJsonFormatter) alike: the same numbers either way.
class MultiRowValues {
 public:
  MultiRowValues(const SessionFrame& f, std::span<double> values) noexcept
      : f_(f), values_(values), have_model_(f.poses->status != TrackStatus::kInvalidFrame) {}
  std::size_t size() const noexcept { return n_; }

  void frame_start() noexcept {
    put(f_.time_s);
    put(static_cast<double>(f_.raw->sequence));
  }
  // Identity i's pose: x_mm .. sz_mm (nan when it is not in the frame's model); its status is text.
  void magnet_pose(int i) noexcept {
    constexpr double kRadToDeg = 57.29577951308232;
    const MagnetTrack& m = f_.poses->magnets[static_cast<std::size_t>(i)];
    const bool have = m.dipole >= 0 && have_model_;
    const DipoleEstimate& d = m.estimate;
    auto v = [&](double x) { put(have ? x : kNan); };
    for (int a = 0; a < 3; ++a) v(d.position(a) * 1e3);
    for (int a = 0; a < 3; ++a) v(d.moment(a));
    v(d.moment_magnitude);
    v(d.polar * kRadToDeg);
    v(d.azimuth * kRadToDeg);
    for (int a = 0; a < 3; ++a) v(d.sigma_position(a) * 1e3);
  }
  // The joint fit's: b0x_uT .. chi2_dof, the magnet count, then missing, rejected and fit_us (the
  // frame's status, text, goes between the count and missing).
  void frame_fit(bool no_timing) noexcept {
    const DipoleFitResult& r = f_.poses->fit;
    auto w = [&](double x) { put(have_model_ ? x : kNan); };
    for (int a = 0; a < 3; ++a) w(r.background(a) * 1e6);
    w(r.residual_rms * 1e6);
    w(r.chi2_per_dof);
    put(static_cast<double>(f_.poses->num_magnets));
    put(static_cast<double>(f_.missing_before));
    put(static_cast<double>(f_.rejected_before));
    if (!no_timing) put(f_.fit_us);
  }
  // Identity i's truth: the scene magnet matched (1-based), its position and moment, error, bound.
  void magnet_truth(int i) noexcept {
    const int j = f_.magnet_truth[static_cast<std::size_t>(i)];
    const Dipole* t = (f_.truth != nullptr && j >= 0 && static_cast<std::size_t>(j) < f_.truth->dipoles.size())
                          ? &f_.truth->dipoles[static_cast<std::size_t>(j)]
                          : nullptr;
    put(t != nullptr ? static_cast<double>(j + 1) : kNan);
    for (int a = 0; a < 3; ++a) put(t != nullptr ? t->position(a) * 1e3 : kNan);
    for (int a = 0; a < 3; ++a) put(t != nullptr ? t->moment(a) : kNan);
    put(t != nullptr ? f_.magnet_error_mm[static_cast<std::size_t>(i)] : kNan);
    put(t != nullptr ? f_.magnet_crb_mm[static_cast<std::size_t>(i)] : kNan);
  }
  void truth_background() noexcept {
    for (int a = 0; a < 3; ++a) put(f_.truth != nullptr ? f_.truth->background(a) * 1e6 : kNan);
  }

 private:
  static constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
  void put(double x) noexcept { values_[n_++] = x; }
  const SessionFrame& f_;
  std::span<double> values_;
  bool have_model_;
  std::size_t n_ = 0;
};
}  // namespace

void PoseRowWriter::write_multi(const SessionFrame& f) noexcept {
  MultiRowValues row(f, multi_values_);
  std::array<std::string_view, kMaxDipoles + 1> texts{};
  row.frame_start();
  for (int i = 0; i < magnets_; ++i) {
    row.magnet_pose(i);
    texts[static_cast<std::size_t>(i)] = status_name(f.poses->magnets[static_cast<std::size_t>(i)].status);
  }
  row.frame_fit(no_timing_);
  texts[static_cast<std::size_t>(magnets_)] = status_name(f.poses->status);
  if (truth_) {
    for (int i = 0; i < magnets_; ++i) row.magnet_truth(i);
    row.truth_background();
  }
  writer_.write(std::span<const double>(multi_values_.data(), row.size()),
                std::span<const std::string_view>(texts.data(), static_cast<std::size_t>(magnets_) + 1));
}

namespace {
// The numbers of a pose row (pose_columns(no_timing, truth), the text column skipped); returns how many.
std::size_t pose_row_values(const SessionFrame& f, bool no_timing, bool truth, std::span<double> values) noexcept {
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
  if (!no_timing) put(f.fit_us);
  if (truth) {
    const bool have_truth = f.truth != nullptr && !f.truth->dipoles.empty();
    const Dipole* t = have_truth ? &f.truth->dipoles[0] : nullptr;
    for (int i = 0; i < 3; ++i) put(t != nullptr ? t->position(i) * 1e3 : nan);
    for (int i = 0; i < 3; ++i) put(t != nullptr ? t->moment(i) : nan);
    for (int i = 0; i < 3; ++i) put(have_truth ? f.truth->background(i) * 1e6 : nan);
    put(f.error_mm);
    put(f.crb_mm);
  }
  return n;
}

// Puts estimate e into a pose row's pose and motion columns (motion_columns() from index motion_at; the
// fit's position moved to fit_*_mm first).
void apply_motion(const MotionEstimate& e, std::span<double> values, std::size_t motion_at, bool no_timing, bool truth) noexcept {
  constexpr double kRadToDeg = 57.29577951308232;
  const double nan = std::nan("");
  for (int i = 0; i < 3; ++i) values[motion_at + static_cast<std::size_t>(i)] = values[2 + static_cast<std::size_t>(i)];
  if (!e.valid) {
    for (int i = 0; i < 3; ++i) values[motion_at + 3 + static_cast<std::size_t>(i)] = nan;
    if (truth) values[motion_at + 6] = nan;
    return;
  }
  for (int i = 0; i < 3; ++i) {
    const auto u = static_cast<std::size_t>(i);
    values[2 + u] = e.position(i) * 1e3;
    values[5 + u] = e.moment(i);
    values[16 + u] = e.sigma_position(i) * 1e3;
    values[motion_at + 3 + u] = e.velocity(i) * 1e3;
  }
  const double mn = e.moment.norm();
  values[8] = mn;
  values[9] = mn > 0 ? std::acos(std::clamp(e.moment.z() / mn, -1.0, 1.0)) * kRadToDeg : nan;
  values[10] = std::atan2(e.moment.y(), e.moment.x()) * kRadToDeg;
  if (truth) {
    // true_x_mm .. true_z_mm follow the timing column.
    const std::size_t t = 21 + (no_timing ? 0u : 1u);
    double e2 = 0.0;
    for (std::size_t i = 0; i < 3; ++i) e2 += std::pow(values[2 + i] - values[t + i], 2);
    values[motion_at + 6] = std::sqrt(e2);
  }
}

// The motion columns' place holders (nan) after a pose row of n values; returns the new count.
std::size_t add_motion_values(std::span<double> values, std::size_t n, bool truth) noexcept {
  const std::size_t m = truth ? 7 : 6;
  for (std::size_t i = 0; i < m; ++i) values[n + i] = std::nan("");
  return n + m;
}
}  // namespace

std::size_t PoseRowWriter::fill(const SessionFrame& f, Values& values) const noexcept {
  const std::size_t n = pose_row_values(f, no_timing_, truth_, values);
  return motion_lag_ >= 0 ? add_motion_values(values, n, truth_) : n;
}

void PoseRowWriter::apply(const MotionEstimate& e, Values& values) const noexcept {
  apply_motion(e, values, motion_at_, no_timing_, truth_);
}

void PoseRowWriter::write(const SessionFrame& f) noexcept {
  if (magnets_ > 1) {
    if (f.poses != nullptr) write_multi(f);
    return;
  }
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

PoseJsonFormatter::PoseJsonFormatter(bool no_timing, bool truth, bool motion)
    : writer_(nullptr, OutputFormat::kJsonl, all_pose_columns(no_timing, truth, motion)),
      no_timing_(no_timing),
      truth_(truth),
      motion_(motion),
      motion_at_(pose_columns(no_timing, truth).size() - 1) {}

std::string_view PoseJsonFormatter::format(const SessionFrame& f) noexcept {
  std::size_t n = pose_row_values(f, no_timing_, truth_, values_);
  if (motion_) {
    n = add_motion_values(values_, n, truth_);
    apply_motion(f.pose->motion, values_, motion_at_, no_timing_, truth_);
  }
  const std::string_view status = status_name(f.pose->status);
  std::string_view row = writer_.format_row(std::span<const double>(values_.data(), n),
                                            std::span<const std::string_view>(&status, 1));
  row.remove_suffix(1);  // the newline
  return row;
}

namespace {
std::vector<Column> multi_json_magnet_columns(bool truth) {
  std::vector<Column> c{{"id", ""}};
  for (const char* n : {"x_mm", "y_mm", "z_mm"}) c.push_back({n, ".4f"});
  for (const char* n : {"mx", "my", "mz", "m_abs"}) c.push_back({n, ".6e"});
  for (const char* n : {"theta_deg", "phi_deg"}) c.push_back({n, ".3f"});
  for (const char* n : {"sx_mm", "sy_mm", "sz_mm"}) c.push_back({n, ".5f"});
  c.push_back({"status", ""});
  if (truth) {
    c.push_back({"truth", ".0f"});
    for (const char* n : {"true_x_mm", "true_y_mm", "true_z_mm"}) c.push_back({n, ".4f"});
    for (const char* n : {"true_mx", "true_my", "true_mz"}) c.push_back({n, ".6e"});
    for (const char* n : {"err_mm", "crb_mm"}) c.push_back({n, ".5f"});
  }
  return c;
}

std::vector<Column> multi_json_tail_columns(bool no_timing, bool truth) {
  std::vector<Column> c;
  for (const char* n : {"b0x_uT", "b0y_uT", "b0z_uT", "residual_uT", "chi2_dof"}) c.push_back({n, ".4f"});
  c.push_back({"num_magnets", ".0f"});
  c.push_back({"status", ""});
  c.push_back({"missing", ".0f"});
  c.push_back({"rejected", ".0f"});
  if (!no_timing) c.push_back({"fit_us", ".1f"});
  if (truth)
    for (const char* n : {"true_b0x_uT", "true_b0y_uT", "true_b0z_uT"}) c.push_back({n, ".4f"});
  return c;
}

constexpr std::array<std::string_view, kMaxDipoles> kMagnetIds{"m1", "m2", "m3", "m4"};
// A formatted row without its newline, and without its braces where the object goes on.
std::string_view row_body(std::string_view row, bool keep_open, bool keep_close) {
  row.remove_suffix(1);  // the newline
  if (!keep_close) row.remove_suffix(1);
  if (!keep_open) row.remove_prefix(1);
  return row;
}
}  // namespace

MultiPoseJsonFormatter::MultiPoseJsonFormatter(int magnets, bool no_timing, bool truth)
    : head_(nullptr, OutputFormat::kJsonl, {{"time_s", ".6f"}, {"seq", ".0f"}}),
      magnet_(nullptr, OutputFormat::kJsonl, multi_json_magnet_columns(truth)),
      tail_(nullptr, OutputFormat::kJsonl, multi_json_tail_columns(no_timing, truth)),
      magnets_(std::clamp(magnets, 1, kMaxDipoles)),
      no_timing_(no_timing),
      truth_(truth) {
  line_.reserve(4096 + 1024 * static_cast<std::size_t>(magnets_));  // a line is some 500 bytes a magnet
}

std::vector<Column> MultiPoseJsonFormatter::frame_columns() const {
  std::vector<Column> c = head_.columns();
  c.push_back({"magnets", ""});
  for (const Column& t : tail_.columns()) c.push_back(t);
  return c;
}

std::string_view MultiPoseJsonFormatter::format(const SessionFrame& f) noexcept {
  line_.clear();
  {
    MultiRowValues v(f, values_);
    v.frame_start();
    line_ += row_body(head_.format_row(std::span<const double>(values_.data(), v.size()), {}), true, false);
  }
  line_ += ",\"magnets\":[";
  for (int i = 0; i < magnets_; ++i) {
    MultiRowValues v(f, values_);
    v.magnet_pose(i);
    if (truth_) v.magnet_truth(i);
    const std::array<std::string_view, 2> texts{kMagnetIds[static_cast<std::size_t>(i)],
                                                status_name(f.poses->magnets[static_cast<std::size_t>(i)].status)};
    if (i != 0) line_ += ',';
    line_ += row_body(magnet_.format_row(std::span<const double>(values_.data(), v.size()), texts), true, true);
  }
  line_ += "],";
  MultiRowValues v(f, values_);
  v.frame_fit(no_timing_);
  if (truth_) v.truth_background();
  const std::string_view status = status_name(f.poses->status);
  line_ += row_body(tail_.format_row(std::span<const double>(values_.data(), v.size()),
                                     std::span<const std::string_view>(&status, 1)),
                    false, true);
  return line_;
}

}  // namespace magtrack
