// Test helper: scratch folders under the system's temporary directory, one per test. Named by a prefix,
// the pid (concurrent ctest runs of two build trees stay apart), the suite and the test, and emptied
// when a test first asks for it: pids are reused (pid_max is often 32768), so a folder of the same name
// may be left from an earlier run, and a test of "a new file" must not find its file there already.
// Every folder a test program made is removed when it ends.
#pragma once

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

namespace magtrack::testing {

namespace scratch_detail {
struct Made {
  std::vector<std::filesystem::path> dirs;
  ~Made() {
    std::error_code ignored;
    for (const auto& d : dirs) std::filesystem::remove_all(d, ignored);
  }
};
inline Made& made() {
  static Made m;
  return m;
}
}  // namespace scratch_detail

// The running test's folder name: prefix, pid, suite, test.
inline std::filesystem::path scratch_path(std::string_view prefix) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  return std::filesystem::temp_directory_path() /
         (std::string(prefix) + std::to_string(::getpid()) + "_" + info->test_suite_name() + "_" + info->name());
}

// A fresh, empty folder for the running test (emptied on every call).
inline std::filesystem::path test_scratch_dir(std::string_view prefix) {
  const std::filesystem::path dir = scratch_path(prefix);
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  auto& dirs = scratch_detail::made().dirs;
  if (dirs.empty() || dirs.back() != dir) dirs.push_back(dir);
  return dir;
}

// The running test's folder: emptied on the test's first call, kept across its later calls.
inline std::filesystem::path test_scratch(std::string_view prefix) {
  static std::string made_for;
  const std::filesystem::path dir = scratch_path(prefix);
  if (made_for != dir.string()) {
    made_for = dir.string();
    return test_scratch_dir(prefix);
  }
  return dir;
}

}  // namespace magtrack::testing
