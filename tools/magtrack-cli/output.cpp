#include "output.hpp"

#include <fmt/format.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <exception>
#include <iterator>
#include <utility>

#include "track.hpp"

namespace magtrack::cli {

std::vector<Column> pose_columns(bool no_timing, bool truth) {
  std::vector<Column> c{
      {"time_s", ".6f"},      {"seq", ".0f"},         {"x_mm", ".4f"},        {"y_mm", ".4f"},
      {"z_mm", ".4f"},        {"mx", ".6e"},          {"my", ".6e"},          {"mz", ".6e"},
      {"m_abs", ".6e"},       {"theta_deg", ".3f"},   {"phi_deg", ".3f"},     {"b0x_uT", ".4f"},
      {"b0y_uT", ".4f"},      {"b0z_uT", ".4f"},      {"residual_uT", ".4f"}, {"chi2_dof", ".4f"},
      {"sx_mm", ".5f"},       {"sy_mm", ".5f"},       {"sz_mm", ".5f"},       {"status", ""},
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

RowWriter::RowWriter(std::FILE* out, OutputFormat format, std::vector<Column> columns)
    : out_(out), format_(format), columns_(std::move(columns)) {
  for (const Column& c : columns_) formats_.push_back("{:" + c.spec + "}");
  if (format_ == OutputFormat::kCsv) {
    line_.clear();
    for (std::size_t i = 0; i < columns_.size(); ++i) {
      if (i != 0) line_ += ',';
      line_ += columns_[i].name;
    }
    line_ += '\n';
    std::fwrite(line_.data(), 1, line_.size(), out_);
  }
}

void RowWriter::write(const std::vector<double>& values, std::string_view status) {
  write(values, std::vector<std::string_view>{status});
}

void RowWriter::write(const std::vector<double>& values, const std::vector<std::string_view>& texts) {
  fmt::memory_buffer b;
  auto it = std::back_inserter(b);
  const bool csv = format_ == OutputFormat::kCsv;
  if (!csv) b.push_back('{');
  std::size_t v = 0;
  std::size_t t = 0;
  for (std::size_t i = 0; i < columns_.size(); ++i) {
    const Column& c = columns_[i];
    if (i != 0) b.push_back(',');
    if (!csv) fmt::format_to(it, "\"{}\":", c.name);
    if (c.spec.empty()) {  // a text column (the status)
      const std::string_view status = t < texts.size() ? texts[t] : std::string_view{};
      ++t;
      if (csv)
        fmt::format_to(it, "{}", status);
      else
        fmt::format_to(it, "\"{}\"", status);
      continue;
    }
    const double x = v < values.size() ? values[v] : std::nan("");
    ++v;
    if (!std::isfinite(x)) {
      fmt::format_to(it, "{}", csv ? "nan" : "null");
    } else {
      fmt::format_to(it, fmt::runtime(formats_[i]), x);
    }
  }
  if (!csv) b.push_back('}');
  b.push_back('\n');
  std::fwrite(b.data(), 1, b.size(), out_);
}

OutputFile::OutputFile(const std::string& path) : path_(path) {
  if (path == "-") return;
  owned_.reset(std::fopen(path.c_str(), "wb"));
  if (!owned_)
    throw RuntimeFailure(fmt::format("cannot write '{}': {}; check that the directory exists and is writable, "
                                     "or use -o - for stdout",
                                     path, std::strerror(errno)));
  out_ = owned_.get();
}

void OutputFile::finish() {
  std::fflush(out_);
  const bool write_failed = std::ferror(out_) != 0;
  if (owned_) {
    out_ = stdout;
    const int rc = std::fclose(owned_.release());
    if (rc != 0 && !write_failed)
      throw RuntimeFailure(fmt::format("writing '{}' failed: {}", path_, std::strerror(errno)));
  }
  if (write_failed)
    throw RuntimeFailure(fmt::format("writing {} failed (disk full or closed pipe?)",
                                     path_ == "-" ? std::string("stdout") : "'" + path_ + "'"));
}

bool parse_number(const std::string& text, double& x) {
  try {
    std::size_t used = 0;
    x = std::stod(text, &used);
    return used == text.size() && std::isfinite(x);
  } catch (const std::exception&) {
    return false;
  }
}

}  // namespace magtrack::cli
