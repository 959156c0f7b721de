// The tests' one reader of the CSV files the tools write (a header line, then comma-separated rows;
// the rows' fields hold no commas): columns by name, fields as text or numbers.
#pragma once

#include <gtest/gtest.h>

#include <cstddef>
#include <sstream>
#include <string>
#include <vector>

namespace magtrack::testing {

struct CsvTable {
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> rows;

  // The index of column `name`; 0 and a test failure when there is none (so that indexing stays in
  // bounds while the test reports it).
  std::size_t col(const std::string& name) const {
    for (std::size_t i = 0; i < header.size(); ++i)
      if (header[i] == name) return i;
    ADD_FAILURE() << "no column " << name;
    return 0;
  }
  bool has(const std::string& name) const {
    for (const std::string& h : header)
      if (h == name) return true;
    return false;
  }
  // Field `name` of row `row` ("" when the row is too short for it).
  const std::string& text(std::size_t row, const std::string& name) const {
    static const std::string kNone;
    const std::size_t c = col(name);
    return c < rows[row].size() ? rows[row][c] : kNone;
  }
  double num(std::size_t row, const std::string& name) const { return std::stod(text(row, name)); }
};

inline std::vector<std::string> split_fields(const std::string& line, char sep = ',') {
  std::vector<std::string> fields(1);
  for (char c : line) {
    if (c == sep) fields.emplace_back();
    else fields.back() += c;
  }
  return fields;
}

// The table of a CSV text: its first line is the header; empty lines are skipped.
inline CsvTable parse_csv(const std::string& text) {
  CsvTable t;
  std::istringstream in(text);
  std::string line;
  if (std::getline(in, line)) t.header = split_fields(line);
  while (std::getline(in, line))
    if (!line.empty()) t.rows.push_back(split_fields(line));
  return t;
}

}  // namespace magtrack::testing
