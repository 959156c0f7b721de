// Command line parsing and line assembly (no device needed).
#include "app/command_parser.hpp"

#include <gtest/gtest.h>

#include <cstring>
#include <string>

namespace magtrack::fw {
namespace {

using app::CommandKind;
using app::ParseError;

app::ParseResult parse(const std::string& s) { return app::parse_command(s.data(), s.size()); }

TEST(CommandParser, EveryCommandAndAlias) {
  const struct { const char* text; CommandKind kind; } cases[] = {
      {"id", CommandKind::kId},         {"version", CommandKind::kId},     {"map", CommandKind::kMap},
      {"start", CommandKind::kStart},   {"stop", CommandKind::kStop},      {"read", CommandKind::kRead},
      {"bin", CommandKind::kBinary},    {"binary", CommandKind::kBinary},  {"ascii", CommandKind::kAscii},
      {"status", CommandKind::kStatus}, {"help", CommandKind::kHelp},      {"temp", CommandKind::kTemp},
      {"scan", CommandKind::kScan},       {"record", CommandKind::kRecord},  {"cal", CommandKind::kCal},
      {"dump", CommandKind::kDump},       {"supply", CommandKind::kSupply},  {"image", CommandKind::kImage},
      {"fault", CommandKind::kFault},   {"dfu", CommandKind::kDfu},
  };
  for (const auto& c : cases) {
    const app::ParseResult r = parse(c.text);
    EXPECT_EQ(r.error, ParseError::kOk) << c.text;
    EXPECT_EQ(r.command.kind, c.kind) << c.text;
  }
}

TEST(CommandParser, CaseAndWhitespaceDoNotMatter) {
  const app::ParseResult r = parse("  RaTe \t 150  ");
  EXPECT_EQ(r.error, ParseError::kOk);
  EXPECT_EQ(r.command.kind, CommandKind::kRate);
  EXPECT_EQ(r.command.arg, 150);
}

TEST(CommandParser, RateLimits) {
  EXPECT_EQ(parse("rate 1").error, ParseError::kOk);
  EXPECT_EQ(parse("rate 200").error, ParseError::kOk);
  EXPECT_EQ(parse("rate 0").error, ParseError::kOutOfRange);
  EXPECT_EQ(parse("rate 201").error, ParseError::kOutOfRange);
  EXPECT_EQ(parse("rate").error, ParseError::kMissingArgument);
  EXPECT_EQ(parse("rate -5").error, ParseError::kBadNumber);
  EXPECT_EQ(parse("rate 12x").error, ParseError::kBadNumber);
  EXPECT_EQ(parse("rate 99999999999").error, ParseError::kBadNumber);
}

TEST(CommandParser, RangeIs200Or500) {
  EXPECT_EQ(parse("range 200").command.arg, 200);
  EXPECT_EQ(parse("range 500").error, ParseError::kOk);
  EXPECT_EQ(parse("range 300").error, ParseError::kOutOfRange);
}

TEST(CommandParser, Rejections) {
  EXPECT_EQ(parse("").error, ParseError::kEmpty);
  EXPECT_EQ(parse("   ").error, ParseError::kEmpty);
  EXPECT_EQ(parse("frobnicate").error, ParseError::kUnknownCommand);
  EXPECT_EQ(parse("star").error, ParseError::kUnknownCommand);
  EXPECT_EQ(parse("startx").error, ParseError::kUnknownCommand);
  EXPECT_EQ(parse("start now").error, ParseError::kUnexpectedArgument);
  EXPECT_EQ(parse("rate 10 20").error, ParseError::kUnexpectedArgument);
}

TEST(LineAssembler, SplitsOnCrLfAndSkipsBlankLines) {
  app::LineAssembler a;
  std::string got;
  for (char c : std::string("id\r\n\r\nrate 5\nmap\r")) {
    if (a.feed(static_cast<std::uint8_t>(c))) got += std::string(a.line(), a.length()) + "|";
  }
  EXPECT_EQ(got, "id|rate 5|map|");
}

TEST(LineAssembler, OverlongLineIsReportedOnceAndTheNextLineIsClean) {
  app::LineAssembler a;
  int lines = 0;
  bool overflow_seen = false;
  for (int i = 0; i < 200; ++i) a.feed('x');
  if (a.feed('\n')) {
    ++lines;
    overflow_seen = a.overflowed();
  }
  for (char c : std::string("stop\n"))
    if (a.feed(static_cast<std::uint8_t>(c))) {
      ++lines;
      EXPECT_FALSE(a.overflowed());
      EXPECT_EQ(std::string(a.line(), a.length()), "stop");
    }
  EXPECT_EQ(lines, 2);
  EXPECT_TRUE(overflow_seen);
}

}  // namespace
}  // namespace magtrack::fw
