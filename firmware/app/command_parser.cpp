#include "app/command_parser.hpp"

namespace magtrack::fw::app {
namespace {

constexpr char lower(char c) { return (c >= 'A' && c <= 'Z') ? static_cast<char>(c - 'A' + 'a') : c; }
constexpr bool space(char c) { return c == ' ' || c == '\t'; }

struct Token {
  const char* p = nullptr;
  std::size_t n = 0;
};

// Next whitespace-separated token from [pos, n).
Token next_token(const char* line, std::size_t n, std::size_t& pos) {
  while (pos < n && space(line[pos])) ++pos;
  Token t{line + pos, 0};
  while (pos < n && !space(line[pos])) ++pos, ++t.n;
  return t;
}

bool equals(Token t, const char* word) {
  std::size_t i = 0;
  for (; i < t.n; ++i)
    if (word[i] == '\0' || lower(t.p[i]) != word[i]) return false;
  return word[i] == '\0';
}

bool to_long(Token t, long& v) {
  if (t.n == 0 || t.n > 9) return false;
  long r = 0;
  for (std::size_t i = 0; i < t.n; ++i) {
    if (t.p[i] < '0' || t.p[i] > '9') return false;
    r = r * 10 + (t.p[i] - '0');
  }
  v = r;
  return true;
}

struct Entry {
  const char* name;
  CommandKind kind;
  bool takes_number;
};
constexpr Entry kCommands[] = {
    {"id", CommandKind::kId, false},         {"version", CommandKind::kId, false},
    {"map", CommandKind::kMap, false},       {"rate", CommandKind::kRate, true},
    {"range", CommandKind::kRange, true},    {"start", CommandKind::kStart, false},
    {"stop", CommandKind::kStop, false},     {"read", CommandKind::kRead, false},
    {"bin", CommandKind::kBinary, false},    {"binary", CommandKind::kBinary, false},
    {"ascii", CommandKind::kAscii, false},   {"status", CommandKind::kStatus, false},
    {"temp", CommandKind::kTemp, false},     {"record", CommandKind::kRecord, false},
    {"cal", CommandKind::kCal, false},       {"dump", CommandKind::kDump, false},
    {"scan", CommandKind::kScan, false},     {"supply", CommandKind::kSupply, false},
    {"image", CommandKind::kImage, false},   {"help", CommandKind::kHelp, false},
    {"filter", CommandKind::kFilter, true},  {"osr", CommandKind::kOsr, true},
    {"oversampling", CommandKind::kOsr, true},
    {"fault", CommandKind::kFault, false},
    {"dfu", CommandKind::kDfu, false},
};

bool in_range(CommandKind kind, long v) {
  switch (kind) {
    case CommandKind::kRate: return v >= kMinRate && v <= kMaxRate;
    case CommandKind::kRange: return v == 200 || v == 500;
    case CommandKind::kFilter: return v >= 0 && v <= 3;
    case CommandKind::kOsr: return v == 1 || v == 2 || v == 4 || v == 8 || v == 16 || v == 32;
    default: return true;
  }
}

}  // namespace

const char* to_string(ParseError e) {
  switch (e) {
    case ParseError::kOk: return "ok";
    case ParseError::kEmpty: return "empty line";
    case ParseError::kUnknownCommand: return "unknown command";
    case ParseError::kMissingArgument: return "missing argument";
    case ParseError::kBadNumber: return "bad number";
    case ParseError::kOutOfRange: return "out of range";
    case ParseError::kUnexpectedArgument: return "unexpected argument";
    case ParseError::kLineTooLong: return "line too long";
  }
  return "unknown";
}

ParseResult parse_command(const char* line, std::size_t n) {
  ParseResult r;
  std::size_t pos = 0;
  const Token name = next_token(line, n, pos);
  if (name.n == 0) return r;  // kEmpty
  const Entry* entry = nullptr;
  for (const Entry& e : kCommands)
    if (equals(name, e.name)) entry = &e;
  if (entry == nullptr) {
    r.error = ParseError::kUnknownCommand;
    return r;
  }
  r.command.kind = entry->kind;
  if (entry->takes_number) {
    const Token arg = next_token(line, n, pos);
    if (arg.n == 0) {
      r.error = ParseError::kMissingArgument;
      return r;
    }
    if (!to_long(arg, r.command.arg)) {
      r.error = ParseError::kBadNumber;
      return r;
    }
    if (!in_range(entry->kind, r.command.arg)) {
      r.error = ParseError::kOutOfRange;
      return r;
    }
  }
  if (next_token(line, n, pos).n != 0) {
    r.error = ParseError::kUnexpectedArgument;
    return r;
  }
  r.error = ParseError::kOk;
  return r;
}

bool LineAssembler::feed(std::uint8_t c) {
  if (done_) {  // the previous line was consumed: start a new one
    len_ = 0;
    overflowed_ = false;
    done_ = false;
  }
  if (c == '\r' || c == '\n') {
    if (len_ == 0 && !overflowed_) return false;  // "\r\n" and blank lines end nothing
    buf_[len_] = '\0';
    done_ = true;
    return true;
  }
  if (len_ == kMaxLine) {
    overflowed_ = true;
    return false;
  }
  buf_[len_++] = static_cast<char>(c);
  return false;
}

}  // namespace magtrack::fw::app
