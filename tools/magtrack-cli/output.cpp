#include "output.hpp"

#include <fmt/format.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <exception>

#include "track.hpp"

namespace magtrack::cli {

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
