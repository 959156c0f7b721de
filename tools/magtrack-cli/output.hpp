// Where magtrack-cli's rows go (an output file or stdout), and its number parsing. The row formats are
// the library's (magtrack/pose_output.hpp).
#pragma once

#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include <magtrack/pose_output.hpp>

namespace magtrack::cli {

using magtrack::Column;
using magtrack::OutputFormat;
using magtrack::RowWriter;

// Refuses, before anything is opened, an output that would destroy what the user owns: the same file
// as one of the inputs (a source spec's files, --array, --calibration; by device and inode, so links are
// caught), or an existing file without --force. Throws UsageError (exit 2).
void check_output(const std::string& output, bool force, const std::vector<std::string>& source_specs,
                  const std::vector<std::string>& input_files);

// Where rows go: stdout for "-", else a file opened for writing (closed with the object): created new,
// or an existing file replaced only with `force` (magtrack::open_output_file). Throws UsageError or
// RuntimeFailure (track.hpp) with what to do when the file cannot be opened.
class OutputFile {
 public:
  OutputFile(const std::string& path, bool force);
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

}  // namespace magtrack::cli
