#include "pose_table.hpp"

#include <fmt/format.h>

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdlib>
#include <limits>
#include <string_view>

#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "track.hpp"

namespace magtrack::cli {

namespace {

constexpr std::uint64_t kMaxPoseFileBytes = 256ull << 20;  // a 100 000-frame run is about 30 MB
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The lines of `bytes` without their line ends ("\n" or "\r\n"); a last empty line is dropped.
std::vector<std::string_view> split_lines(std::string_view bytes) {
  std::vector<std::string_view> lines;
  while (!bytes.empty()) {
    const std::size_t end = bytes.find('\n');
    std::string_view line = bytes.substr(0, end);
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    lines.push_back(line);
    if (end == std::string_view::npos) break;
    bytes.remove_prefix(end + 1);
  }
  return lines;
}

std::vector<std::string_view> split_cells(std::string_view line) {
  std::vector<std::string_view> cells;
  for (;;) {
    const std::size_t comma = line.find(',');
    cells.push_back(line.substr(0, comma));
    if (comma == std::string_view::npos) return cells;
    line.remove_prefix(comma + 1);
  }
}

bool blank(std::string_view s) { return s.find_first_not_of(" \t") == std::string_view::npos; }

// A CSV cell as a number: the whole cell (blanks around allowed), "nan"/"inf" included; empty is NaN.
bool parse_number(std::string_view cell, double& x) {
  while (!cell.empty() && (cell.front() == ' ' || cell.front() == '\t')) cell.remove_prefix(1);
  while (!cell.empty() && (cell.back() == ' ' || cell.back() == '\t')) cell.remove_suffix(1);
  if (cell.empty()) {
    x = kNaN;
    return true;
  }
  const std::string text(cell);
  char* end = nullptr;
  x = std::strtod(text.c_str(), &end);
  return end == text.c_str() + text.size();
}

std::vector<PoseTable::Column> header_columns(const std::vector<std::string>& names) {
  std::vector<PoseTable::Column> columns;
  for (const std::string& n : names) columns.push_back({n, is_word_column(n), {}, {}});
  return columns;
}

// lines[first] is the header line.
PoseTable read_csv(const std::string& path, const std::vector<std::string_view>& lines, std::size_t first) {
  std::vector<std::string> names;
  for (const std::string_view cell : split_cells(lines[first])) names.emplace_back(cell);
  PoseTable table{header_columns(names), 0};
  for (std::size_t i = first + 1; i < lines.size(); ++i) {
    if (blank(lines[i])) continue;
    const std::vector<std::string_view> cells = split_cells(lines[i]);
    if (cells.size() != names.size())
      throw UsageError(fmt::format("{}: line {}: {} cells, the header line has {}", path, i + 1, cells.size(),
                                   names.size()));
    for (std::size_t c = 0; c < cells.size(); ++c) {
      PoseTable::Column& col = table.columns[c];
      if (col.words) {
        col.texts.emplace_back(cells[c]);
        continue;
      }
      double x = 0.0;
      if (!parse_number(cells[c], x))
        throw UsageError(fmt::format("{}: line {}, column '{}': '{}' is not a number", path, i + 1, col.name,
                                     printable(cells[c], 40)));
      col.numbers.push_back(x);
    }
    ++table.rows;
  }
  return table;
}

nlohmann::json parse_json_line(const std::string& path, std::size_t line_no, std::string_view line) {
  nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
  if (j.is_discarded() || !j.is_object())
    throw UsageError(fmt::format("{}: line {}: not a JSON object (JSONL: one object per line)", path, line_no));
  return j;
}

void append_json_value(const std::string& path, std::size_t line_no, PoseTable::Column& col, const nlohmann::json& row) {
  const auto it = row.find(col.name);
  if (it == row.end())
    throw UsageError(fmt::format("{}: line {}: no key '{}' (the first line has it)", path, line_no, col.name));
  if (col.words) {
    if (!it->is_string())
      throw UsageError(fmt::format("{}: line {}, key '{}': expected a word, e.g. \"converged\"", path, line_no, col.name));
    col.texts.push_back(it->get<std::string>());
  } else if (it->is_null()) {
    col.numbers.push_back(kNaN);
  } else if (it->is_number()) {
    col.numbers.push_back(it->get<double>());
  } else {
    throw UsageError(fmt::format("{}: line {}, key '{}': {} is not a number", path, line_no, col.name,
                                 printable(it->dump(), 40)));
  }
}

PoseTable read_jsonl(const std::string& path, const std::vector<std::string_view>& lines, std::size_t first) {
  PoseTable table;
  for (std::size_t i = first; i < lines.size(); ++i) {
    if (blank(lines[i])) continue;
    const nlohmann::json row = parse_json_line(path, i + 1, lines[i]);
    if (table.columns.empty()) {
      std::vector<std::string> names;
      for (const auto& item : row.items()) names.push_back(item.key());
      table.columns = header_columns(names);
    }
    for (PoseTable::Column& col : table.columns) append_json_value(path, i + 1, col, row);
    ++table.rows;
  }
  return table;
}

}  // namespace

bool is_word_column(const std::string& name) { return name == "status" || name.ends_with("_status"); }

const PoseTable::Column* PoseTable::find(const std::string& name) const {
  for (const Column& c : columns)
    if (c.name == name) return &c;
  return nullptr;
}

const std::vector<double>* PoseTable::numbers(const std::string& name) const {
  const Column* c = find(name);
  return c != nullptr && !c->words ? &c->numbers : nullptr;
}

PoseTable read_pose_table(const std::string& path) {
  std::string bytes;
  try {
    bytes = read_regular_file(path, kMaxPoseFileBytes, "pose file");
  } catch (const Error& e) {
    throw UsageError(e.what());
  }
  const std::vector<std::string_view> lines = split_lines(bytes);
  std::size_t first = 0;
  while (first < lines.size() && blank(lines[first])) ++first;
  if (first == lines.size())
    throw UsageError(fmt::format("{}: empty: no header line and no rows (write it with magtrack-cli track -o)", path));
  const std::string_view head = lines[first].substr(lines[first].find_first_not_of(" \t"));
  PoseTable table = head.front() == '{' ? read_jsonl(path, lines, first) : read_csv(path, lines, first);
  if (table.rows == 0) throw UsageError(fmt::format("{}: no rows below the header line", path));
  return table;
}

}  // namespace magtrack::cli
