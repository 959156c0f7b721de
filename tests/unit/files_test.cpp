// magtrack/files.hpp: bounded reads of regular files only, outputs that never destroy an input, never
// replace without being asked, never write through a planted link; escaping of untrusted text.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "magtrack/error.hpp"
#include "magtrack/files.hpp"
#include "magtrack/source.hpp"
#include "scratch_dir.hpp"

namespace {

namespace fs = std::filesystem;
using magtrack::Error;
using magtrack::ErrorKind;
using magtrack::Overwrite;
using ::testing::HasSubstr;

fs::path scratch(const std::string& name) { return magtrack::testing::test_scratch("magtrack_files_test_") / name; }

void write(const fs::path& p, const std::string& text) {
  std::ofstream(p, std::ios::binary) << text;
}

std::string read(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

template <class F>
Error error_of(F&& f) {
  try {
    f();
  } catch (const Error& e) {
    return e;
  }
  ADD_FAILURE() << "no magtrack::Error thrown";
  return Error("none");
}

TEST(ReadRegularFile, ReadsAFileWithinItsLimit) {
  const fs::path p = scratch("a.json");
  write(p, "{\"x\": 1}");
  EXPECT_EQ(magtrack::read_regular_file(p, 100, "test file"), "{\"x\": 1}");
  EXPECT_EQ(magtrack::read_regular_file(p, 8, "test file"), "{\"x\": 1}");  // exactly the limit
}

TEST(ReadRegularFile, RefusesAFileOverItsLimitBeforeReadingIt) {
  const fs::path p = scratch("big.json");
  { std::ofstream(p, std::ios::binary); }
  fs::resize_file(p, magtrack::kMaxJsonFileBytes + 1);  // sparse: nothing to read if the check were late
  const Error e = error_of([&] { (void)magtrack::read_regular_file(p, magtrack::kMaxJsonFileBytes, "sensor array file"); });
  EXPECT_THAT(e.what(), HasSubstr(p.string()));
  EXPECT_THAT(e.what(), HasSubstr("16777217 bytes, over the 16 MiB limit for a sensor array file"));  // before reading
  EXPECT_EQ(e.kind(), ErrorKind::kInvalidInput);
}

TEST(ReadRegularFile, RefusesDevicesPipesAndDirectoriesWithoutBlocking) {
  // /dev/zero would grow the buffer without end; a FIFO without a writer would block the open forever.
  EXPECT_THAT(error_of([] { (void)magtrack::read_regular_file("/dev/zero", 1 << 20, "calibration file"); }).what(),
              HasSubstr("is a character device, not a calibration file"));
  const fs::path fifo = scratch("pipe");
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  EXPECT_THAT(error_of([&] { (void)magtrack::read_regular_file(fifo, 1 << 20, "sensor array file"); }).what(),
              HasSubstr("is a named pipe"));
  EXPECT_THAT(error_of([&] { (void)magtrack::read_regular_file(fifo.parent_path(), 1 << 20, "sensor array file"); }).what(),
              HasSubstr("is a directory"));
  EXPECT_THAT(error_of([&] { (void)magtrack::read_regular_file(scratch("missing.json"), 10, "sensor array file"); }).what(),
              HasSubstr("cannot open sensor array file (no such file)"));
  EXPECT_FALSE(magtrack::is_recording_file(fifo.string()));  // looked into without blocking
}

TEST(RefuseOutputOverInput, CatchesTheSameFileByNameLinkAndHardLink) {
  const fs::path in = scratch("run.mtrec");
  write(in, "precious");
  const fs::path sym = scratch("sym.csv");
  const fs::path hard = scratch("hard.csv");
  fs::create_symlink(in, sym);
  fs::create_hard_link(in, hard);
  const std::vector<fs::path> inputs{in};
  for (const fs::path& out : {in, sym, hard}) {
    const Error e = error_of([&] { magtrack::refuse_output_over_input(out, inputs); });
    EXPECT_THAT(e.what(), HasSubstr("would destroy the input")) << out;
  }
  EXPECT_NO_THROW(magtrack::refuse_output_over_input(scratch("new.csv"), inputs));  // not there yet
  EXPECT_NO_THROW(magtrack::refuse_output_over_input("/dev/null", std::vector<fs::path>{"/dev/null"}));
  EXPECT_EQ(read(in), "precious");
}

TEST(WriteFileAtomically, CreatesRefusesAnExistingFileAndReplacesOnlyWhenAsked) {
  const fs::path p = scratch("cal.json");
  magtrack::write_file_atomically(p, "one", Overwrite::kRefuse);
  EXPECT_EQ(read(p), "one");
  const Error e = error_of([&] { magtrack::write_file_atomically(p, "two", Overwrite::kRefuse); });
  EXPECT_THAT(e.what(), HasSubstr("already exists"));
  EXPECT_THAT(e.what(), HasSubstr("use Overwrite::kReplace to replace it"));  // the library's words; the tools say --force
  EXPECT_EQ(read(p), "one");
  magtrack::write_file_atomically(p, "three", Overwrite::kReplace);
  EXPECT_EQ(read(p), "three");
  // No temporary is left behind.
  std::size_t files = 0;
  for (const auto& entry : fs::directory_iterator(p.parent_path())) files += entry.is_regular_file() ? 1u : 0u;
  EXPECT_EQ(files, 1u);
}

TEST(WriteFileAtomically, ReplacesALinkItselfNeverItsTarget) {
  const fs::path victim = scratch("victim.txt");
  write(victim, "keep me");
  const fs::path out = scratch("dl.img");
  fs::create_symlink(victim, out);
  EXPECT_THAT(error_of([&] { magtrack::write_file_atomically(out, "image", Overwrite::kRefuse); }).what(),
              HasSubstr("already exists"));
  magtrack::write_file_atomically(out, "image", Overwrite::kReplace);
  EXPECT_FALSE(fs::is_symlink(out));
  EXPECT_EQ(read(out), "image");
  EXPECT_EQ(read(victim), "keep me");
}

TEST(WriteFileAtomically, WritesDevicesAsTheyAre) {
  EXPECT_NO_THROW(magtrack::write_file_atomically("/dev/null", "x", Overwrite::kRefuse));
  EXPECT_THAT(error_of([] { magtrack::write_file_atomically("/dev/full", "x", Overwrite::kRefuse); }).what(),
              HasSubstr("No space left on device"));
  EXPECT_THAT(error_of([&] { magtrack::write_file_atomically(scratch("d").parent_path(), "x", Overwrite::kReplace); }).what(),
              HasSubstr("is a directory"));
}

TEST(OpenOutputFile, NewExistingDanglingLinkAndDevice) {
  const fs::path p = scratch("rows.csv");
  int fd = magtrack::open_output_file(p, Overwrite::kRefuse, "output");
  ASSERT_GE(fd, 0);
  ASSERT_EQ(::write(fd, "abc", 3), 3);
  ::close(fd);
  EXPECT_THAT(error_of([&] { (void)magtrack::open_output_file(p, Overwrite::kRefuse, "output"); }).what(),
              HasSubstr("already exists"));
  fd = magtrack::open_output_file(p, Overwrite::kReplace, "output");
  ::close(fd);
  EXPECT_EQ(read(p), "");  // replaced: truncated

  // A planted dangling link: creating through it would make a file where the link points.
  const fs::path target = scratch("planted-target");
  const fs::path link = scratch("out.csv");
  fs::create_symlink(target, link);
  for (Overwrite o : {Overwrite::kRefuse, Overwrite::kReplace})
    EXPECT_THAT(error_of([&] { (void)magtrack::open_output_file(link, o, "output"); }).what(),
                HasSubstr("link to nothing"));
  EXPECT_FALSE(fs::exists(target));

  fd = magtrack::open_output_file("/dev/null", Overwrite::kRefuse, "output");  // holds nothing to lose
  EXPECT_GE(fd, 0);
  ::close(fd);
}

TEST(FilesReadBySource, NamesTheFilesOfFileSpecs) {
  const fs::path p = scratch("x.mtrec");
  write(p, "x");
  EXPECT_EQ(magtrack::files_read_by_source("rec:" + p.string()), std::vector<fs::path>{p});
  EXPECT_EQ(magtrack::files_read_by_source("file:" + p.string()), std::vector<fs::path>{p});
  EXPECT_EQ(magtrack::files_read_by_source(p.string()), std::vector<fs::path>{p});
  EXPECT_EQ(magtrack::files_read_by_source("sim:--scene tumble --eeprom b.eeprom"), std::vector<fs::path>{"b.eeprom"});
  EXPECT_TRUE(magtrack::files_read_by_source("usb").empty());
  EXPECT_EQ(magtrack::files_read_by_source("-"), std::vector<fs::path>{"/dev/stdin"});  // whatever stdin is
}

TEST(Printable, EscapesControlCharactersAndBadUtf8KeepsText) {
  EXPECT_EQ(magtrack::printable("bench unit 3"), "bench unit 3");
  EXPECT_EQ(magtrack::printable("a\x1b[2Jb"), "a\\x1b[2Jb");
  EXPECT_EQ(magtrack::printable(std::string("x\r\nfake line\0y", 14)), "x\\x0d\\x0afake line\\x00y");
  EXPECT_EQ(magtrack::printable("back\\slash"), "back\\\\slash");
  EXPECT_EQ(magtrack::printable("caf\xc3\xa9 \xe2\x80\x94 ok"), "caf\xc3\xa9 \xe2\x80\x94 ok");  // UTF-8 kept
  EXPECT_EQ(magtrack::printable("\xc2\x9b" "31m"), "\\xc2\\x9b31m");  // C1 CSI escaped
  EXPECT_EQ(magtrack::printable("\xff\xfe"), "\\xff\\xfe");
  EXPECT_EQ(magtrack::printable(std::string(300, 'a'), 10), std::string(10, 'a') + "...");
}

}  // namespace
