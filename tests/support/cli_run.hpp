// Test helper: a tool run to its end by the shell (std::system) in a scratch directory, its stdout and
// stderr captured through files, and the rows of a CSV it wrote.
#pragma once

#include <sys/wait.h>

#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include "process.hpp"

namespace magtrack::testing {

struct CliRun {
  int exit_code = -1;  // -1: killed by a signal
  std::string out, err;
};

// Runs `command` (shell syntax) in `dir` with stdin from /dev/null; stdout and stderr go through
// dir/stdout.txt and dir/stderr.txt.
inline CliRun run_in(const std::filesystem::path& dir, const std::string& command) {
  const std::filesystem::path out = dir / "stdout.txt", err = dir / "stderr.txt";
  const std::string cmd = "cd '" + dir.string() + "' && " + command + " >'" + out.string() + "' 2>'" + err.string() +
                          "' </dev/null";
  const int status = std::system(cmd.c_str());
  CliRun r;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.out = slurp_file(out);
  r.err = slurp_file(err);
  return r;
}

// The rows of a CSV file below its header line.
inline std::vector<std::string> csv_rows(const std::filesystem::path& p) {
  std::istringstream lines(slurp_file(p));
  std::vector<std::string> rows;
  std::string row;
  std::getline(lines, row);
  while (std::getline(lines, row)) rows.push_back(row);
  return rows;
}

}  // namespace magtrack::testing
