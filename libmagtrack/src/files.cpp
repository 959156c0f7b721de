// Safe reading and writing of the user's files (magtrack/files.hpp).
#include "magtrack/files.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <fmt/format.h>

#include <algorithm>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <utility>
#include <vector>

#include "magtrack/error.hpp"

namespace magtrack {
namespace {

std::string limit_text(std::uint64_t bytes) {
  if (bytes >= (1u << 20) && bytes % (1u << 20) == 0) return fmt::format("{} MiB", bytes >> 20);
  if (bytes >= (1u << 10) && bytes % (1u << 10) == 0) return fmt::format("{} KiB", bytes >> 10);
  return fmt::format("{} bytes", bytes);
}

// Closes a descriptor on every path out of a scope.
struct FdCloser {
  int fd;
  ~FdCloser() {
    if (fd >= 0) ::close(fd);
  }
  int release() { return std::exchange(fd, -1); }
};

// What kind of thing a non-regular file is, for messages.
const char* kind_of(mode_t mode) {
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISFIFO(mode)) return "a named pipe";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISSOCK(mode)) return "a socket";
  return "not a regular file";
}

std::string exists_message(const std::filesystem::path& path) {
  return fmt::format("'{}' already exists and would be replaced: use --force to replace it, or write elsewhere",
                     path.string());
}

void write_all(int fd, std::string_view bytes, const std::filesystem::path& shown_as) {
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0)
      throw Error(fmt::format("writing '{}' failed: {}", shown_as.string(), n < 0 ? std::strerror(errno) : "no space"),
                  ErrorKind::kUnavailable);
    done += static_cast<std::size_t>(n);
  }
}

// A new, empty file beside `path` that no one else has opened: mkstemp's O_EXCL never follows a link.
std::pair<int, std::string> create_temporary_beside(const std::filesystem::path& path) {
  const std::filesystem::path dir = path.has_parent_path() ? path.parent_path() : std::filesystem::path(".");
  std::string name = (dir / ("." + path.filename().string() + ".XXXXXX")).string();
  std::vector<char> buf(name.begin(), name.end());
  buf.push_back('\0');
  const int fd = ::mkostemp(buf.data(), O_CLOEXEC);
  if (fd < 0)
    throw Error(fmt::format("cannot write '{}': {}; check that the folder '{}' exists and is writable", path.string(),
                            std::strerror(errno), dir.string()),
                ErrorKind::kUnavailable);
  // mkstemp makes 0600; an output is an ordinary file (0666 less the umask).
  const mode_t mask = ::umask(0);
  ::umask(mask);
  (void)::fchmod(fd, 0666 & ~mask);
  return {fd, std::string(buf.data())};
}

// Moves the finished temporary into place. Without replacement, link(2) fails when the path appeared
// meanwhile, so nothing that exists is ever replaced.
void move_into_place(const std::string& tmp, const std::filesystem::path& path, Overwrite overwrite) {
  if (overwrite == Overwrite::kReplace) {
    if (::rename(tmp.c_str(), path.c_str()) != 0) {
      const int err = errno;
      ::unlink(tmp.c_str());
      throw Error(fmt::format("cannot write '{}': {}", path.string(), std::strerror(err)), ErrorKind::kUnavailable);
    }
    return;
  }
  if (::link(tmp.c_str(), path.c_str()) == 0) {
    ::unlink(tmp.c_str());
    return;
  }
  const int err = errno;
  ::unlink(tmp.c_str());
  if (err == EEXIST) throw Error(exists_message(path));
  throw Error(fmt::format("cannot write '{}': {}", path.string(), std::strerror(err)), ErrorKind::kUnavailable);
}

std::string link_target(const std::filesystem::path& path) {
  std::error_code ec;
  return std::filesystem::read_symlink(path, ec).string();
}

}  // namespace

std::string read_regular_file(const std::filesystem::path& path, std::uint64_t max_bytes, std::string_view what) {
  // O_NONBLOCK: opening a FIFO must not wait for a writer; it is refused below.
  FdCloser fd{::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK)};
  if (fd.fd < 0) {
    const int err = errno;
    if (err == ENOENT) throw Error(fmt::format("{}: cannot open {} (no such file)", path.string(), what));
    throw Error(fmt::format("{}: cannot open {} ({})", path.string(), what, std::strerror(err)));
  }
  struct stat st {};
  if (::fstat(fd.fd, &st) != 0)
    throw Error(fmt::format("{}: cannot read {} ({})", path.string(), what, std::strerror(errno)));
  if (!S_ISREG(st.st_mode))
    throw Error(fmt::format("{}: is {}, not a {} (give a regular file)", path.string(), kind_of(st.st_mode), what));
  const auto size = static_cast<std::uint64_t>(st.st_size);
  if (size > max_bytes)
    throw Error(fmt::format("{}: {} bytes, over the {} limit for a {} (docs/cli.md, Limits)", path.string(), size,
                            limit_text(max_bytes), what));
  // Read what is there, at most one byte past the limit (the file may grow while it is read).
  std::string bytes(static_cast<std::size_t>(size), '\0');
  std::size_t done = 0;
  for (;;) {
    if (done == bytes.size()) {
      if (bytes.size() > max_bytes) break;
      bytes.resize(std::min<std::uint64_t>(max_bytes + 1, bytes.size() + 65536));
    }
    const ssize_t n = ::read(fd.fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw Error(fmt::format("{}: read error ({})", path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
    if (n == 0) break;
    done += static_cast<std::size_t>(n);
  }
  if (done > max_bytes)
    throw Error(fmt::format("{}: over the {} limit for a {} (docs/cli.md, Limits)", path.string(),
                            limit_text(max_bytes), what));
  bytes.resize(done);
  return bytes;
}

std::optional<FileIdentity> file_identity(const std::filesystem::path& path) {
  struct stat st {};
  if (path.empty() || ::stat(path.c_str(), &st) != 0) return std::nullopt;
  return FileIdentity{static_cast<std::uint64_t>(st.st_dev), static_cast<std::uint64_t>(st.st_ino)};
}

void refuse_output_over_input(const std::filesystem::path& output, std::span<const std::filesystem::path> inputs) {
  const std::optional<FileIdentity> out = file_identity(output);
  if (!out) return;
  struct stat st {};
  // A device (/dev/null, a terminal) is not a file the user owns data in, even when it is also an input.
  if (::stat(output.c_str(), &st) == 0 && !S_ISREG(st.st_mode)) return;
  for (const std::filesystem::path& in : inputs) {
    if (file_identity(in) == out)
      throw Error(fmt::format("the output '{}' is the input '{}' (the same file{}): writing it would destroy the "
                              "input; choose another output",
                              output.string(), in.string(), output == in ? "" : ", through a link"));
  }
}

void write_file_atomically(const std::filesystem::path& path, std::string_view bytes, Overwrite overwrite) {
  struct stat st {};
  if (::lstat(path.c_str(), &st) == 0) {
    if (S_ISDIR(st.st_mode)) throw Error(fmt::format("'{}' is a directory: give a file name", path.string()));
    if (S_ISCHR(st.st_mode) || S_ISFIFO(st.st_mode)) {
      // /dev/null or a named pipe: written as it is (it cannot be renamed over, and holds nothing).
      FdCloser fd{::open(path.c_str(), O_WRONLY | O_CLOEXEC)};
      if (fd.fd < 0)
        throw Error(fmt::format("cannot write '{}': {}", path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
      write_all(fd.fd, bytes, path);
      return;
    }
    if (overwrite == Overwrite::kRefuse) throw Error(exists_message(path));
  }
  auto [raw_fd, tmp] = create_temporary_beside(path);
  FdCloser fd{raw_fd};
  try {
    write_all(fd.fd, bytes, path);
    if (::fsync(fd.fd) != 0 && errno != EINVAL)
      throw Error(fmt::format("writing '{}' failed: {}", path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
    if (::close(fd.release()) != 0)
      throw Error(fmt::format("writing '{}' failed: {}", path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
  } catch (...) {
    ::unlink(tmp.c_str());
    throw;
  }
  move_into_place(tmp, path, overwrite);
}

int open_output_file(const std::filesystem::path& path, Overwrite overwrite, std::string_view what) {
  // A new file: O_EXCL | O_NOFOLLOW, so a planted (even dangling) link is never written through.
  int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0666);
  if (fd >= 0) return fd;
  if (errno != EEXIST)
    throw Error(fmt::format("cannot write {} '{}': {}; check that the folder exists and is writable", what,
                            path.string(), std::strerror(errno)),
                ErrorKind::kUnavailable);
  struct stat target {};
  if (::stat(path.c_str(), &target) != 0)
    throw Error(fmt::format("'{}' is a link to nothing ('{}' does not exist): not following it; remove the link or "
                            "write elsewhere",
                            path.string(), link_target(path)));
  if (S_ISDIR(target.st_mode)) throw Error(fmt::format("'{}' is a directory: give a file name", path.string()));
  if (S_ISREG(target.st_mode) && overwrite == Overwrite::kRefuse) throw Error(exists_message(path));
  fd = ::open(path.c_str(), O_WRONLY | O_CLOEXEC);
  if (fd < 0)
    throw Error(fmt::format("cannot write {} '{}': {}", what, path.string(), std::strerror(errno)),
                ErrorKind::kUnavailable);
  FdCloser guard{fd};
  struct stat opened {};
  if (::fstat(fd, &opened) != 0 || opened.st_ino != target.st_ino || opened.st_dev != target.st_dev)
    throw Error(fmt::format("'{}' changed while it was opened: try again", path.string()), ErrorKind::kUnavailable);
  if (S_ISREG(opened.st_mode) && ::ftruncate(fd, 0) != 0)
    throw Error(fmt::format("cannot replace '{}': {}", path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
  return guard.release();
}

std::string printable(std::string_view text, std::size_t max_chars) {
  std::string out;
  std::size_t chars = 0;
  auto escape = [&](unsigned char c) { out += fmt::format("\\x{:02x}", c); };
  for (std::size_t i = 0; i < text.size(); ++chars) {
    if (chars == max_chars) {
      out += "...";
      break;
    }
    const auto c = static_cast<unsigned char>(text[i]);
    if (c == '\\') {
      out += "\\\\";
      ++i;
    } else if (c < 0x20 || c == 0x7f) {
      escape(c);
      ++i;
    } else if (c < 0x80) {
      out += static_cast<char>(c);
      ++i;
    } else {
      // A well-formed UTF-8 sequence (no overlong forms, no C1 controls U+0080..U+009F) is kept whole.
      const std::size_t len = c >= 0xf0 && c <= 0xf4 ? 4 : c >= 0xe0 ? (c <= 0xef ? 3 : 0) : c >= 0xc2 ? 2 : 0;
      bool ok = len != 0 && i + len <= text.size();
      for (std::size_t k = 1; ok && k < len; ++k) ok = (static_cast<unsigned char>(text[i + k]) & 0xc0) == 0x80;
      if (ok && c == 0xc2 && static_cast<unsigned char>(text[i + 1]) < 0xa0) ok = false;  // C1 control
      if (ok && c == 0xe0 && static_cast<unsigned char>(text[i + 1]) < 0xa0) ok = false;  // overlong
      if (ok && c == 0xf0 && static_cast<unsigned char>(text[i + 1]) < 0x90) ok = false;  // overlong
      if (ok && c == 0xf4 && static_cast<unsigned char>(text[i + 1]) > 0x8f) ok = false;  // > U+10FFFF
      if (ok && c == 0xed && static_cast<unsigned char>(text[i + 1]) > 0x9f) ok = false;  // surrogates
      if (ok) {
        out.append(text.substr(i, len));
        i += len;
      } else {
        escape(c);
        ++i;
      }
    }
  }
  return out;
}

}  // namespace magtrack
