// Pose rows as CSV (header line + one line per frame) or JSON Lines (one object per frame).
#pragma once

#include <cstdio>
#include <memory>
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
  bool is_stdout() const { return owned_ == nullptr; }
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
// b0z_uT residual_uT chi2_dof sx_mm sy_mm sz_mm status; then fit_us unless `no_timing`; then the truth
// columns when `truth` (true_x_mm true_y_mm true_z_mm true_mx true_my true_mz true_b0x_uT true_b0y_uT
// true_b0z_uT err_mm crb_mm). "status" is the only text column; the row gives it separately.
std::vector<Column> pose_columns(bool no_timing, bool truth);

class RowWriter {
 public:
  // Writes to `out` (not owned). The CSV header is written by the constructor.
  RowWriter(std::FILE* out, OutputFormat format, std::vector<Column> columns);

  // values: one per column except "status" (same order, skipping it); non-finite numbers print as
  // "nan" in CSV and null in JSON.
  void write(const std::vector<double>& values, std::string_view status);
  // Several text columns (every column with an empty spec), filled from `texts` in order.
  void write(const std::vector<double>& values, const std::vector<std::string_view>& texts);
  const std::vector<Column>& columns() const { return columns_; }

 private:
  std::FILE* out_;
  OutputFormat format_;
  std::vector<Column> columns_;
  std::vector<std::string> formats_;  // "{:<spec>}" per column
  std::string line_;
};

}  // namespace magtrack::cli
