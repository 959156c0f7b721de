// Poses (and raw or calibrated readings) as rows: CSV (a header line, then one line per frame) or JSON
// Lines (one object per frame). The columns are documented in docs/cli.md ("Output").
//
// Fast: each row is printed by hand into one reused buffer sized for the longest row (no locale, no
// allocation once the buffer has grown; fmt's exact output byte for byte, fmt itself only for the rare
// numbers the fast paths leave to it) and written in blocks of 64 KiB.
#pragma once

#include "magtrack/export.hpp"

#include <array>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/session.hpp"
#include "magtrack/tracker.hpp"

namespace magtrack {

enum class OutputFormat { kCsv, kJsonl };

// One output column: its name and how its number is printed (fmt spec without braces, e.g. ".4f"; empty
// for a text column).
struct MAGTRACK_EXPORT Column {
  std::string name;
  std::string spec;
};

// The pose columns, in order. Always: time_s seq x_mm y_mm z_mm mx my mz m_abs theta_deg phi_deg b0x_uT
// b0y_uT b0z_uT residual_uT chi2_dof sx_mm sy_mm sz_mm status missing rejected; then fit_us unless
// `no_timing`; then the truth columns when `truth` (true_x_mm true_y_mm true_z_mm true_mx true_my
// true_mz true_b0x_uT true_b0y_uT true_b0z_uT err_mm crb_mm). "status" is the only text column.
MAGTRACK_EXPORT std::vector<Column> pose_columns(bool no_timing, bool truth);
// Several magnets (magnets >= 2): time_s seq; per identity i = 1..magnets m<i>_x_mm m<i>_y_mm m<i>_z_mm
// m<i>_mx m<i>_my m<i>_mz m<i>_m_abs m<i>_theta_deg m<i>_phi_deg m<i>_sx_mm m<i>_sy_mm m<i>_sz_mm
// m<i>_status; then b0x_uT b0y_uT b0z_uT residual_uT chi2_dof magnets status missing rejected; fit_us
// unless `no_timing`; with `truth`, per identity m<i>_truth (the scene magnet matched, 1-based)
// m<i>_true_x_mm m<i>_true_y_mm m<i>_true_z_mm m<i>_true_mx m<i>_true_my m<i>_true_mz m<i>_err_mm
// m<i>_crb_mm, then true_b0x_uT true_b0y_uT true_b0z_uT. The status columns are the text columns.
// magnets = 1 gives pose_columns().
MAGTRACK_EXPORT std::vector<Column> multi_pose_columns(int magnets, bool no_timing, bool truth);
// With a motion filter, appended to those: fit_x_mm fit_y_mm fit_z_mm (the fit's own position; x_mm ..
// sz_mm and the moment columns then hold the filter's estimate) vx_mm_s vy_mm_s vz_mm_s (its velocity),
// and filter_err_mm (its position error) when `truth`.
MAGTRACK_EXPORT std::vector<Column> motion_columns(bool truth);

// Readings (`stream`): time_s seq then x<k> y<k> z<k> per sensor column, counts; with `field`, the field
// instead: bx<k>_uT by<k>_uT bz<k>_uT per array sensor (nan when not valid); then missing rejected.
MAGTRACK_EXPORT std::vector<Column> stream_columns(std::size_t sensors, bool field);

// The status column: "converged" for an accepted pose (tracking or reacquired), else the Tracker's reason
// ("lost", "magnet_absent", "invalid_frame").
MAGTRACK_EXPORT const char* status_name(TrackStatus status) noexcept;

class MAGTRACK_EXPORT RowWriter {
 public:
  // Writes to `out` (not owned). The CSV header is written by the constructor. Rows are buffered:
  // written when 64 KiB are pending, by flush(), and by the destructor. out == nullptr: a formatter
  // only (format_row(); no header, and write() must not be called).
  RowWriter(std::FILE* out, OutputFormat format, std::vector<Column> columns);
  ~RowWriter();
  RowWriter(const RowWriter&) = delete;
  RowWriter& operator=(const RowWriter&) = delete;

  // values: one per column except the text columns (same order, skipping them); non-finite numbers
  // print as "nan" in CSV and null in JSON. No allocation once the buffer has grown to its size.
  void write(std::span<const double> values, std::string_view status);
  // Several text columns (every column with an empty spec), filled from `texts` in order.
  void write(std::span<const double> values, std::span<const std::string_view> texts);
  void write(const std::vector<double>& values, const std::vector<std::string_view>& texts) {
    write(std::span<const double>(values), std::span<const std::string_view>(texts));
  }
  // Formats one row (as write() would, with its newline) into a buffer of its own and returns it, valid
  // until the next call; nothing is written or counted. No allocation once the buffer has grown.
  std::string_view format_row(std::span<const double> values, std::span<const std::string_view> texts);
  // Writes the pending rows to the FILE and flushes it (for live output).
  void flush();
  const std::vector<Column>& columns() const { return columns_; }
  std::uint64_t rows() const { return rows_; }

 private:
  // How a number column is printed: fixed with 0..6 decimals, or exponent with 6.
  enum class Kind : std::uint8_t { kText, kF0, kF1, kF3, kF4, kF5, kF6, kE6, kOther };
  struct Buffer;
  void write_pending();
  void append_row(Buffer& to, std::span<const double> values, std::span<const std::string_view> texts);

  std::FILE* out_;
  OutputFormat format_;
  std::vector<Column> columns_;
  std::vector<Kind> kinds_;
  std::vector<std::string> formats_;  // "{:<spec>}" for kOther
  std::vector<std::string> keys_;     // JSON: "\"name\":"
  std::unique_ptr<Buffer> buffer_;
  std::unique_ptr<Buffer> line_;  // format_row()'s
  std::size_t max_row_bytes_ = 0;  // the longest row the columns can make, texts aside
  std::uint64_t rows_ = 0;
};

// Writes a session's tracked frames as pose rows (pose_columns(no_timing, truth)). No allocation.
// motion_lag >= 0: the tracker runs a motion filter; its estimate fills the pose columns and
// motion_columns(truth) are added. motion_lag > 0: its fixed-lag smoother's, and every row goes out
// motion_lag frames late (held in a ring allocated here); finish() writes the last ones.
class MAGTRACK_EXPORT PoseRowWriter {
 public:
  // magnets > 1: the rows of multi_pose_columns() from SessionFrame::poses (no motion filter: motion_lag
  // is then ignored).
  PoseRowWriter(std::FILE* out, OutputFormat format, bool no_timing, bool truth, int magnets = 1, int motion_lag = -1);
  // frame.pose (one magnet) or frame.poses (several) must be set (a tracking session).
  void write(const SessionFrame& frame) noexcept;
  // With the smoother: the rows still held, with the smoother's last estimates from `filter`.
  void finish(MotionFilter* filter) noexcept;
  void flush() { writer_.flush(); }
  std::uint64_t rows() const { return writer_.rows(); }

 private:
  using Values = std::array<double, 48>;
  struct Held {
    Values values{};
    std::size_t count = 0;
    std::uint64_t sequence = 0;
    const char* status = "";
  };
  void write_multi(const SessionFrame& frame) noexcept;
  std::size_t fill(const SessionFrame& frame, Values& values) const noexcept;
  // Puts estimate e into a row's pose and motion columns (the fit's position moved to fit_*_mm first).
  void apply(const MotionEstimate& e, Values& values) const noexcept;
  void emit_oldest(const MotionEstimate* smoothed) noexcept;

  RowWriter writer_;
  bool no_timing_, truth_;
  int magnets_ = 1;
  int motion_lag_;
  std::size_t motion_at_ = 0;  // index of fit_x_mm
  Values values_{};
  std::array<double, 160> multi_values_{};
  std::vector<Held> held_;  // ring of motion_lag + 1 rows
  std::size_t head_ = 0, count_ = 0;
};

// One pose as one JSON object, the same keys and numbers as a JSON Lines row of PoseRowWriter (without
// the newline): what a live stream sends per frame. `motion`: with the motion filter's columns (its
// estimate, as PoseRowWriter with motion_lag 0). No allocation once its buffer has grown.
class MAGTRACK_EXPORT PoseJsonFormatter {
 public:
  PoseJsonFormatter(bool no_timing, bool truth, bool motion = false);
  // frame.pose must be set. Valid until the next call.
  std::string_view format(const SessionFrame& frame) noexcept;
  const std::vector<Column>& columns() const { return writer_.columns(); }

 private:
  RowWriter writer_;
  bool no_timing_, truth_, motion_;
  std::size_t motion_at_;
  std::array<double, 48> values_{};
};

// Several magnets' pose as one JSON object (what the live stream sends per frame with --magnets N > 1):
// the frame's keys of a multi_pose_columns() row with the magnets as an array of objects, one per
// identity, each with the one-magnet keys:
//   {"time_s", "seq", "magnets": [{"id": "m1", "x_mm" .. "sz_mm", "status"[, "truth", "true_x_mm" ..
//    "true_mz", "err_mm", "crb_mm"]}, ...], "b0x_uT" .. "chi2_dof", "num_magnets" (the row's "magnets":
//    how many are in the model), "status", "missing", "rejected"[, "fit_us"][, "true_b0x_uT" ..]}
// The numbers are those of PoseRowWriter's row (the m<i>_ columns of identity i). No allocation once
// its buffers have grown.
class MAGTRACK_EXPORT MultiPoseJsonFormatter {
 public:
  MultiPoseJsonFormatter(int magnets, bool no_timing, bool truth);
  // frame.poses must be set. Valid until the next call.
  std::string_view format(const SessionFrame& frame) noexcept;
  int magnets() const { return magnets_; }
  // The keys of one magnet's object, and of the frame's (the array aside), in order.
  const std::vector<Column>& magnet_columns() const { return magnet_.columns(); }
  std::vector<Column> frame_columns() const;

 private:
  RowWriter head_, magnet_, tail_;
  int magnets_;
  bool no_timing_, truth_;
  std::array<double, 48> values_{};
  std::string line_;
};

}  // namespace magtrack
