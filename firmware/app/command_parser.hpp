// The ASCII command line (paper Section 8, "Parser"): line assembly and parsing, no side effects.
// Commands (case-insensitive, one per line, CR and/or LF terminated):
//   id | version      identification and firmware version
//   map               sensor map (bit mask of connected sensors) and K
//   scan              probe and initialise the sensors again, then answer like map
//   rate <1..200>     sampling rate in Sa/s
//   range <200|500>   full scale in uT
//   filter <0..3>     noise suppression filter: 0 off, 1 low, 2 middle, 3 high
//   osr <1|2|4|8|16|32>  over-sampling ratio (oversampling is a synonym); `rate` picks it again
//   start | stop      continuous acquisition
//   read              one on-demand measurement (one frame)
//   bin | binary      binary frames (magtrack wire format)
//   ascii             decimal text lines
//   status            counters and last errors
//   temp              board temperature in degC
//   supply            supply voltage in mV
//   record            record calibration data to the EEPROM at the current rate (until full or stop)
//   cal               describe the recording stored in the EEPROM
//   dump              send the stored recording as binary frames (seq = record index)
//   image             send the stored EEPROM image: "ok image bytes=<N>", then exactly N raw bytes
//   dfu               restart into the STM32's ROM bootloader (USB DFU) for a firmware update
//   help              the list above
#pragma once

#include <cstddef>
#include <cstdint>

namespace magtrack::fw::app {

enum class CommandKind : std::uint8_t {
  kId, kMap, kRate, kRange, kStart, kStop, kRead, kBinary, kAscii, kStatus, kTemp, kRecord, kCal, kDump, kImage, kScan, kSupply, kHelp,
  kFilter, kOsr, kFault, kDfu
};

enum class ParseError : std::uint8_t {
  kOk = 0,
  kEmpty,               // blank line (ignored by the console)
  kUnknownCommand,
  kMissingArgument,
  kBadNumber,
  kOutOfRange,
  kUnexpectedArgument,
  kLineTooLong,
};
const char* to_string(ParseError e);

struct Command {
  CommandKind kind = CommandKind::kHelp;
  long arg = 0;
};

struct ParseResult {
  ParseError error = ParseError::kEmpty;
  Command command{};
};

inline constexpr long kMinRate = 1;
inline constexpr long kMaxRate = 200;

ParseResult parse_command(const char* line, std::size_t n);

// Collects received bytes into lines. A line longer than kMaxLine is reported once as too long and
// discarded up to its end, so a garbage stream can never overflow or wedge the parser.
class LineAssembler {
 public:
  static constexpr std::size_t kMaxLine = 63;
  // Returns true when a line ended with this byte: then line()/length()/overflowed() describe it.
  bool feed(std::uint8_t c);
  const char* line() const { return buf_; }
  std::size_t length() const { return len_; }
  bool overflowed() const { return overflowed_; }

 private:
  char buf_[kMaxLine + 1] = {};
  std::size_t len_ = 0;
  bool overflowed_ = false;
  bool done_ = false;
};

}  // namespace magtrack::fw::app
