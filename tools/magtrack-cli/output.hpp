// Pose rows as CSV (header line + one line per frame) or JSON Lines (one object per frame).
//
// Fast enough for the 200,000 frames/s of `track` from a file: rows are formatted with compiled fmt
// formats (no locale, no allocation) into one reused buffer, written in large blocks.
#pragma once

#include <fmt/format.h>

#include <cstdint>
#include <cstdio>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace magtrack::cli {

enum class OutputFormat { kCsv, kJsonl };

// Where rows go: stdout for "-", else a file opened for writing (closed with the object). Throws
// RuntimeFailure (track.hpp) with what to do when the file cannot be opened.
class OutputFile {
 public:
  explicit OutputFile(const std::string& path);
  std::FILE* get() const { return out_; }
  bool is_stdout() const { return path_ == "-"; }
  // Flushes and closes; throws RuntimeFailure when anything written was lost (disk full, closed pipe).
  void finish();

 private:
  std::string path_;
  struct Closer {
    void operator()(std::FILE* f) const { std::fclose(f); }
  };
  std::unique_ptr<std::FILE, Closer> owned_;
  std::FILE* out_ = stdout;
};

// The whole of `text` as a finite number.
bool parse_number(const std::string& text, double& x);

// One output column: its name and how its number is printed (fmt spec without braces, e.g. ".4f").
struct Column {
  std::string name;
  std::string spec;
};

// The columns, in order. Always: time_s seq x_mm y_mm z_mm mx my mz m_abs theta_deg phi_deg b0x_uT b0y_uT
// b0z_uT residual_uT chi2_dof sx_mm sy_mm sz_mm status missing rejected; then fit_us unless `no_timing`;
// then the truth columns when `truth` (true_x_mm true_y_mm true_z_mm true_mx true_my true_mz true_b0x_uT
// true_b0y_uT true_b0z_uT err_mm crb_mm). "status" is the only text column; the row gives it separately.
std::vector<Column> pose_columns(bool no_timing, bool truth);

// Raw counts (`stream`): time_s seq then x<k> y<k> z<k> per sensor column, counts; with `field`, the
// field instead: bx<k>_uT by<k>_uT bz<k>_uT per array sensor (nan when not valid); then missing rejected.
std::vector<Column> stream_columns(std::size_t sensors, bool field);

class RowWriter {
 public:
  // Writes to `out` (not owned). The CSV header is written by the constructor. Rows are buffered:
  // written when 64 KiB are pending, by flush(), and by the destructor.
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
  // Writes the pending rows to the FILE and flushes it (for live output).
  void flush();
  const std::vector<Column>& columns() const { return columns_; }
  std::uint64_t rows() const { return rows_; }

 private:
  // How a number column is printed: fixed with 0..6 decimals, or exponent with 6.
  enum class Kind : std::uint8_t { kText, kF0, kF1, kF3, kF4, kF5, kF6, kE6, kOther };
  void write_pending();

  std::FILE* out_;
  OutputFormat format_;
  std::vector<Column> columns_;
  std::vector<Kind> kinds_;
  std::vector<std::string> formats_;  // "{:<spec>}" for kOther
  std::vector<std::string> keys_;     // JSON: "\"name\":"
  fmt::memory_buffer buffer_;
  std::uint64_t rows_ = 0;
};

}  // namespace magtrack::cli
