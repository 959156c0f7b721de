// `plot`'s input: the rows `track` wrote (CSV or JSONL, docs/cli.md, Output columns) as columns.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

namespace magtrack::cli {

// The columns of a pose file, by name in file order. Status columns (`status`, `m<i>_status`) hold
// words; every other column numbers (a missing value, "nan", an empty CSV cell or JSON null, is NaN).
struct PoseTable {
  struct Column {
    std::string name;
    bool words = false;
    std::vector<double> numbers;      // when !words
    std::vector<std::string> texts;   // when words
  };
  std::vector<Column> columns;
  std::size_t rows = 0;

  // The column called `name`, or nullptr.
  const Column* find(const std::string& name) const;
  // Its numbers, or nullptr when there is no such numeric column.
  const std::vector<double>* numbers(const std::string& name) const;
};

// Whether a column of this name holds words (the status columns).
bool is_word_column(const std::string& name);

// Reads `path` (at most 256 MiB): JSONL when its first non-blank character is '{', else CSV with a header
// line. Throws UsageError naming the file and the line (and column) of an empty file, a header without
// rows, a row with the wrong number of cells, a non-numeric cell in a numeric column, or a line that is
// no JSON object.
PoseTable read_pose_table(const std::string& path);

}  // namespace magtrack::cli
