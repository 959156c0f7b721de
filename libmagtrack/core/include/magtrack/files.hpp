// Reading and writing the user's files safely: every file the library reads is size-limited and must be
// a regular file (a FIFO or /dev/zero would block or grow without bound); every file it writes is created
// without following a planted link, replaces an existing file only when asked, and is never one of the
// run's inputs (compared by device and inode, so a symlink or hard link to the input is caught too).
//
// POSIX only (open(2) flags O_EXCL, O_NOFOLLOW; rename(2) within one folder, so a reader never sees half
// a file). Errors are magtrack::Error naming the path: kInvalidInput for what the user can fix (a
// directory given as a file, a file over its limit, an output that exists or is the input), kUnavailable
// for what the system refused (permissions, a full disk).
#pragma once

#include <cstdint>
#include <filesystem>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include "magtrack/export.hpp"

namespace magtrack {

// Documented limits (docs/cli.md, "Limits"). A JSON file is a few KiB; an EEPROM image at most 128 KiB.
inline constexpr std::uint64_t kMaxJsonFileBytes = 16u << 20;          // array and calibration JSON
inline constexpr std::uint64_t kMaxCalibrationImageBytes = 1u << 20;   // EEPROM image dump
inline constexpr std::uint64_t kMaxCalibrationCsvBytes = 256u << 20;   // calibration CSV, in all
inline constexpr std::size_t kMaxCalibrationCsvLineBytes = 4096;       // one CSV line
inline constexpr std::size_t kMaxCalibrationCsvRows = 1'000'000;       // readings in one CSV

// The whole of a regular file of at most max_bytes. `what` names the file in errors ("sensor array
// file"). The size is checked before anything is read; a FIFO, device or directory is refused without
// blocking.
MAGTRACK_EXPORT std::string read_regular_file(const std::filesystem::path& path, std::uint64_t max_bytes,
                                              std::string_view what);

// The identity of the file a path names (links followed), or nothing when it names none.
struct FileIdentity {
  std::uint64_t device = 0;
  std::uint64_t inode = 0;
  friend bool operator==(const FileIdentity&, const FileIdentity&) = default;
};
MAGTRACK_EXPORT std::optional<FileIdentity> file_identity(const std::filesystem::path& path);

// Throws Error (kInvalidInput) when `output` names the same file as any of `inputs` (inputs that are
// not files, such as "-" or "usb", are skipped; so is an output that does not exist yet).
MAGTRACK_EXPORT void refuse_output_over_input(const std::filesystem::path& output,
                                              std::span<const std::filesystem::path> inputs);

// What an output may do to a file already at its path.
enum class Overwrite { kRefuse, kReplace };

// Writes a whole file: the bytes go to a new temporary file in the target's folder (created with O_EXCL,
// so a planted file or link there is never written through), then it is renamed over the path. With
// kRefuse an existing path is an error naming Overwrite::kReplace and nothing is written.
MAGTRACK_EXPORT void write_file_atomically(const std::filesystem::path& path, std::string_view bytes,
                                           Overwrite overwrite);

// Opens a file for writing as a stream (rows written while a run goes on) and returns its descriptor
// (O_CLOEXEC; the caller closes it). A new path is created with O_EXCL (a dangling link is not
// followed). An existing regular file is an error with kRefuse, truncated with kReplace. A device or FIFO
// (/dev/null, a named pipe) is written as it is: it holds nothing to lose. `what` names it in errors.
MAGTRACK_EXPORT int open_output_file(const std::filesystem::path& path, Overwrite overwrite, std::string_view what);

// Text from an untrusted file (a recording's device id or note, a calibration's serial) fit for a
// terminal: control characters (ESC, CR, LF, NUL, DEL, C1) become \xNN, backslashes \\, invalid UTF-8
// bytes \xNN; at most max_chars characters, then "...".
MAGTRACK_EXPORT std::string printable(std::string_view text, std::size_t max_chars = 200);

}  // namespace magtrack
