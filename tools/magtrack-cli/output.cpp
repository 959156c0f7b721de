#include "output.hpp"

#include <fmt/format.h>

#include <cerrno>
#include <cstring>
#include <exception>
#include <filesystem>

#include <unistd.h>

#include <magtrack/files.hpp>
#include <magtrack/source.hpp>

#include "track.hpp"

namespace magtrack::cli {

void check_output(const std::string& output, bool force, const std::vector<std::string>& source_specs,
                  const std::vector<std::string>& input_files) {
  if (output.empty() || output == "-") return;
  std::vector<std::filesystem::path> inputs;
  for (const std::string& spec : source_specs)
    for (std::filesystem::path& p : files_read_by_source(spec)) inputs.push_back(std::move(p));
  for (const std::string& f : input_files)
    if (!f.empty()) inputs.emplace_back(f);
  try {
    refuse_output_over_input(output, inputs);
  } catch (const Error& e) {
    throw UsageError(e.what());
  }
  std::error_code ec;
  if (!force && std::filesystem::is_regular_file(output, ec))
    throw UsageError(fmt::format("'{}' already exists and would be replaced: use --force to replace it, or write elsewhere",
                                 output));
}

OutputFile::OutputFile(const std::string& path, bool force) : path_(path) {
  if (path == "-") return;
  int fd = -1;
  try {
    fd = open_output_file(path, force ? Overwrite::kReplace : Overwrite::kRefuse, "output");
  } catch (const Error& e) {
    if (e.kind() == ErrorKind::kInvalidInput) throw UsageError(e.what());
    throw RuntimeFailure(fmt::format("{}, or use -o - for stdout", e.what()));
  }
  owned_.reset(::fdopen(fd, "wb"));
  if (!owned_) {
    const int err = errno;
    ::close(fd);
    throw RuntimeFailure(fmt::format("cannot write '{}': {}", path, std::strerror(err)));
  }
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

}  // namespace magtrack::cli
