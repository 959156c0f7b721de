// Safe reading and writing of the user's files (magtrack/files.hpp).
#include "magtrack/files.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <fmt/format.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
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
  return fmt::format("'{}' already exists and would be replaced: use Overwrite::kReplace to replace it, or write elsewhere",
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

// A new, empty file beside `path` that no one else has opened: a random name created with O_EXCL |
// O_NOFOLLOW (never through a planted file or link), mode 0666 less the umask (applied by the kernel:
// no process-wide umask() call, which would race with other threads).
std::pair<int, std::string> create_temporary_beside(const std::filesystem::path& path) {
  const std::filesystem::path dir = path.has_parent_path() ? path.parent_path() : std::filesystem::path(".");
  static std::atomic<std::uint64_t> counter{0};
  for (int attempt = 0; attempt < 100; ++attempt) {
    const std::uint64_t salt = (static_cast<std::uint64_t>(::getpid()) << 32) ^
                               static_cast<std::uint64_t>(std::random_device{}()) ^ counter.fetch_add(1);
    const std::string name = (dir / fmt::format(".{}.{:012x}.tmp", path.filename().string(), salt & 0xffffffffffffu)).string();
    const int fd = ::open(name.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0666);
    if (fd >= 0) return {fd, name};
    if (errno != EEXIST) break;
  }
  throw Error(fmt::format("cannot write '{}': {}; check that the folder '{}' exists and is writable", path.string(),
                          std::strerror(errno), dir.string()),
              ErrorKind::kUnavailable);
}

// Moves the finished temporary into place. Without replacement it must not replace a path that appeared
// meanwhile: renameat2(RENAME_NOREPLACE), else link(2) (both fail with EEXIST), else (a file system with
// neither, e.g. vfat) a rename after a last check.
void move_into_place(const std::string& tmp, const std::filesystem::path& path, Overwrite overwrite) {
  int rc = 0;
  if (overwrite == Overwrite::kReplace) {
    rc = ::rename(tmp.c_str(), path.c_str());
  } else {
    rc = ::renameat2(AT_FDCWD, tmp.c_str(), AT_FDCWD, path.c_str(), RENAME_NOREPLACE);
    if (rc != 0 && (errno == EINVAL || errno == ENOSYS)) {
      rc = ::link(tmp.c_str(), path.c_str());
      if (rc == 0) {
        ::unlink(tmp.c_str());
        return;
      }
      if (errno == EPERM || errno == ENOTSUP) {
        struct stat st {};
        rc = ::lstat(path.c_str(), &st) == 0 ? (errno = EEXIST, -1) : ::rename(tmp.c_str(), path.c_str());
      }
    }
  }
  if (rc == 0) return;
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
  // Looked at before it is opened: opening a device can have effects (a tty, a tape) and a FIFO would
  // wait for a writer. Opened with O_NONBLOCK | O_NOCTTY all the same, and checked again (the path may
  // have changed in between).
  struct stat st {};
  auto refuse_unless_regular = [&](const struct stat& s) {
    if (!S_ISREG(s.st_mode))
      throw Error(fmt::format("{}: is {}, not a {} (give a regular file)", path.string(), kind_of(s.st_mode), what));
  };
  auto cannot_open = [&](int err) {
    const bool users_fault = err == ENOENT || err == ENOTDIR || err == ELOOP || err == ENAMETOOLONG;
    throw Error(fmt::format("{}: cannot open {} ({})", path.string(), what,
                            err == ENOENT ? std::string("no such file") : std::string(std::strerror(err))),
                users_fault ? ErrorKind::kInvalidInput : ErrorKind::kUnavailable);
  };
  if (::stat(path.c_str(), &st) != 0) cannot_open(errno);
  refuse_unless_regular(st);
  FdCloser fd{::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY)};
  if (fd.fd < 0) cannot_open(errno);
  if (::fstat(fd.fd, &st) != 0)
    throw Error(fmt::format("{}: cannot read {} ({})", path.string(), what, std::strerror(errno)), ErrorKind::kUnavailable);
  refuse_unless_regular(st);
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
  mode_t keep_mode = 0;
  if (::lstat(path.c_str(), &st) == 0) {
    if (S_ISDIR(st.st_mode)) throw Error(fmt::format("'{}' is a directory: give a file name", path.string()));
    if (S_ISBLK(st.st_mode)) throw Error(fmt::format("'{}' is a block device: not written", path.string()));
    if (S_ISCHR(st.st_mode) || S_ISFIFO(st.st_mode)) {
      // /dev/null or a named pipe: written as it is (it cannot be renamed over, and holds nothing).
      FdCloser fd{::open(path.c_str(), O_WRONLY | O_CLOEXEC | O_NOCTTY)};
      if (fd.fd < 0)
        throw Error(fmt::format("cannot write '{}': {}", path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
      write_all(fd.fd, bytes, path);
      return;
    }
    if (overwrite == Overwrite::kRefuse) throw Error(exists_message(path));
    if (S_ISREG(st.st_mode)) keep_mode = st.st_mode & 07777;  // a replaced file keeps its permissions
  }
  auto [raw_fd, tmp] = create_temporary_beside(path);
  FdCloser fd{raw_fd};
  try {
    if (keep_mode != 0) (void)::fchmod(fd.fd, keep_mode);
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

namespace {

// Creates `path` anew (O_EXCL | O_NOFOLLOW: never through a planted file or link) with `mode`.
int create_new(const std::filesystem::path& path, mode_t mode, std::string_view what) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, mode);
  if (fd >= 0) return fd;
  if (errno == EEXIST)
    throw Error(fmt::format("'{}' appeared while it was being replaced: try again", path.string()), ErrorKind::kUnavailable);
  throw Error(fmt::format("cannot write {} '{}': {}; check that the folder exists and is writable", what, path.string(),
                          std::strerror(errno)),
              ErrorKind::kUnavailable);
}

}  // namespace

int open_output_file(const std::filesystem::path& path, Overwrite overwrite, std::string_view what) {
  // A new file: O_EXCL | O_NOFOLLOW, so a planted (even dangling) link is never written through.
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0666);
  if (fd >= 0) return fd;
  if (errno != EEXIST)
    throw Error(fmt::format("cannot write {} '{}': {}; check that the folder exists and is writable", what,
                            path.string(), std::strerror(errno)),
                ErrorKind::kUnavailable);
  struct stat link {}, target {};
  const bool is_link = ::lstat(path.c_str(), &link) == 0 && S_ISLNK(link.st_mode);
  const bool has_target = ::stat(path.c_str(), &target) == 0;
  if (is_link && !has_target)
    throw Error(fmt::format("'{}' is a link to nothing ('{}' does not exist): not following it; remove the link or "
                            "write elsewhere",
                            path.string(), link_target(path)));
  if (!has_target)
    throw Error(fmt::format("cannot write {} '{}': {}", what, path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
  if (S_ISDIR(target.st_mode)) throw Error(fmt::format("'{}' is a directory: give a file name", path.string()));
  if (S_ISBLK(target.st_mode)) throw Error(fmt::format("'{}' is a block device: not written", path.string()));
  if (!S_ISREG(target.st_mode)) {
    // A character device or a pipe (/dev/null, /dev/stdout, a FIFO): holds nothing to lose, written as it is.
    const int dev = ::open(path.c_str(), O_WRONLY | O_CLOEXEC | O_NOCTTY);
    if (dev < 0)
      throw Error(fmt::format("cannot write {} '{}': {}", what, path.string(), std::strerror(errno)),
                  ErrorKind::kUnavailable);
    return dev;
  }
  if (overwrite == Overwrite::kRefuse) throw Error(exists_message(path));
  // Replaced: the name is unlinked and created anew, so neither a link's target nor another hard link to
  // the old file is written (truncating in place would empty every name of it).
  if (::unlink(path.c_str()) != 0)
    throw Error(fmt::format("cannot replace '{}': {}", path.string(), std::strerror(errno)), ErrorKind::kUnavailable);
  return create_new(path, is_link ? 0666 : (target.st_mode & 07777), what);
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
