// Test helper: a tool run to its end by the shell (std::system) in a scratch directory, its stdout and
// stderr captured through files, and the rows of a CSV it wrote. Every integration test that runs the
// built tools goes through here, so the capture and the exit-status rules are written once.
#pragma once

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <sstream>
#include <string>
#include <string_view>
#include <vector>

#include "process.hpp"
#include "scratch_dir.hpp"

namespace magtrack::testing {

struct CliRun {
  int exit_code = -1;  // -1: killed by a signal
  std::string out, err;
};

// `line` (shell syntax) with the build's tools first on PATH, so documented commands run as written.
inline std::string with_build_tools_on_path(const std::string& build_dir, const std::string& line) {
  return "PATH='" + build_dir + "/tools:" + build_dir + "/firmware-host':\"$PATH\" && { " + line + " ; }";
}

// Runs `command` (shell syntax) in `dir`, its stdin the output of `producer` (a shell command run there)
// or /dev/null when there is none; stdout and stderr go through dir/stdout.txt and dir/stderr.txt.
inline CliRun run_piped_in(const std::filesystem::path& dir, const std::string& producer, const std::string& command) {
  const std::filesystem::path out = dir / "stdout.txt", err = dir / "stderr.txt";
  // The braces let the command's own redirections (`< x.bin`, `2>&1`) override these.
  const std::string cmd = "cd '" + dir.string() + "' && " + (producer.empty() ? "" : producer + " | ") + "{ " +
                          command + " ; } >'" + out.string() + "' 2>'" + err.string() + "'" +
                          (producer.empty() ? " </dev/null" : "");
  const int status = std::system(cmd.c_str());
  CliRun r;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.out = slurp_file(out);
  r.err = slurp_file(err);
  return r;
}

// Runs `command` (shell syntax) in `dir` with stdin from /dev/null.
inline CliRun run_in(const std::filesystem::path& dir, const std::string& command) {
  return run_piped_in(dir, "", command);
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
