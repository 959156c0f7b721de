// The firmware update client (magtrack/dfu.hpp): image checks, the DfuSe layout string, and the
// download protocol against a simulated DfuSe device (tests/support/fake_dfuse_device.hpp).
#include "magtrack/dfu.hpp"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <random>

#include <unistd.h>

#include "fake_dfuse_device.hpp"

namespace magtrack {
namespace {

using test::FakeDfuseDevice;
using ::testing::HasSubstr;

void put_word(std::vector<std::uint8_t>& b, std::size_t index, std::uint32_t w) {
  for (std::size_t i = 0; i < 4; ++i) b[index * 4 + i] = static_cast<std::uint8_t>(w >> (8 * i));
}

// An image laid out as the firmware's: the vector table (stack top at the end of SRAM, every handler
// Thumb code after the table), then random "code".
std::vector<std::uint8_t> make_image(std::size_t bytes, std::uint32_t seed = 1) {
  std::vector<std::uint8_t> b(bytes);
  std::mt19937 rng(seed);
  for (auto& x : b) x = static_cast<std::uint8_t>(rng());
  put_word(b, 0, 0x2002'0000);
  for (std::size_t i = 1; i < 98; ++i) put_word(b, i, i == 7 ? 0u : 0x0800'0189u + 2u * static_cast<std::uint32_t>(i));
  return b;
}

std::string refusal(std::vector<std::uint8_t> bytes) {
  try {
    check_firmware_image(std::move(bytes), "fw.bin");
  } catch (const Error& e) {
    return e.what();
  }
  return "accepted";
}

TEST(FirmwareImage, AcceptsAnImageForTheBoard) {
  const FirmwareImage image = check_firmware_image(make_image(27196), "fw.bin");
  EXPECT_EQ(image.initial_sp, 0x2002'0000u);
  EXPECT_EQ(image.reset_vector, 0x0800'018Bu);
  EXPECT_EQ(image.bytes.size(), 27196u);
}

TEST(FirmwareImage, RefusesWhatIsNotAnImageForTheBoard) {
  EXPECT_THAT(refusal({}), HasSubstr("fw.bin: empty file"));
  EXPECT_THAT(refusal(make_image(1024 * 1024 + 4)), HasSubstr("do not fit the 1024 KB flash"));
  EXPECT_THAT(refusal(std::vector<std::uint8_t>(100, 0)),
              HasSubstr("shorter than the 392-byte vector table"));
  std::vector<std::uint8_t> elf = make_image(4096);
  elf[0] = 0x7F, elf[1] = 'E', elf[2] = 'L', elf[3] = 'F';
  EXPECT_THAT(refusal(elf), HasSubstr("an ELF file"));
  const std::string hex = ":020000040800F2\n:10000000000002208901000800000000000000005D\n";
  EXPECT_THAT(refusal(std::vector<std::uint8_t>(hex.begin(), hex.end())), HasSubstr("an Intel HEX file"));

  std::vector<std::uint8_t> b = make_image(4096);
  put_word(b, 0, 0x2003'0000);  // past the 128 KB of SRAM
  EXPECT_THAT(refusal(b), HasSubstr("initial stack pointer 0x20030000"));
  put_word(b, 0, 0x2001'FFFE);  // not word-aligned
  EXPECT_THAT(refusal(b), HasSubstr("initial stack pointer"));
  put_word(b, 0, 0x1001'0000);  // the top of CCM is a valid stack
  EXPECT_EQ(refusal(b), "accepted");

  b = make_image(4096);
  put_word(b, 1, 0x0800'0200);  // no Thumb bit
  EXPECT_THAT(refusal(b), HasSubstr("reset vector 0x08000200 is not a Thumb address"));
  put_word(b, 1, 0x0800'2001);  // past the end of a 4 KB image
  EXPECT_THAT(refusal(b), HasSubstr("reset vector 0x08002001 is not an address inside the image"));
  put_word(b, 1, 0x0000'0189);  // linked for address 0 (another board's memory map)
  EXPECT_THAT(refusal(b), HasSubstr("reset vector"));
  b = make_image(4096);
  put_word(b, 40, 0x0800'0300);  // an interrupt handler without the Thumb bit
  EXPECT_THAT(refusal(b), HasSubstr("vector 40"));
}

TEST(FirmwareImage, ReadsARegularFileOnly) {
  const auto dir = std::filesystem::temp_directory_path() / ("magtrack_dfu_test_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const auto path = dir / "fw.bin";
  const std::vector<std::uint8_t> bytes = make_image(5000);
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  EXPECT_EQ(read_firmware_image(path).bytes, bytes);
  EXPECT_THROW(read_firmware_image(dir), Error);
  EXPECT_THROW(read_firmware_image(dir / "missing.bin"), Error);
  EXPECT_THROW(read_firmware_image("/dev/zero"), Error);
  std::filesystem::remove_all(dir);
}

TEST(DfuseLayout, ParsesTheF405Bootloader) {
  const DfuMemoryLayout l = parse_dfuse_layout(FakeDfuseDevice::kF405Layout);
  EXPECT_EQ(l.name, "Internal Flash");
  ASSERT_EQ(l.sectors.size(), 12u);
  EXPECT_EQ(l.sectors[0].address, 0x0800'0000u);
  EXPECT_EQ(l.sectors[0].bytes, 16u * 1024);
  EXPECT_EQ(l.sectors[4].address, 0x0801'0000u);
  EXPECT_EQ(l.sectors[4].bytes, 64u * 1024);
  EXPECT_EQ(l.sectors[5].address, 0x0802'0000u);
  EXPECT_EQ(l.sectors[11].address + l.sectors[11].bytes, 0x0810'0000u);
  EXPECT_TRUE(l.sectors[0].readable && l.sectors[0].erasable && l.sectors[0].writable);
  ASSERT_NE(l.sector_at(0x0800'4001), nullptr);
  EXPECT_EQ(l.sector_at(0x0800'4001)->address, 0x0800'4000u);
  EXPECT_EQ(l.sector_at(0x0810'0000), nullptr);

  // Option bytes: two regions, read-only ('a') and a byte unit.
  const DfuMemoryLayout o = parse_dfuse_layout("@Option Bytes  /0x1FFFC000/01*016 e/0x1FFEC000/02*008Ba");
  ASSERT_EQ(o.sectors.size(), 3u);
  EXPECT_TRUE(o.sectors[0].readable && o.sectors[0].writable && !o.sectors[0].erasable);
  EXPECT_EQ(o.sectors[2].address, 0x1FFE'C008u);
  EXPECT_TRUE(o.sectors[2].readable && !o.sectors[2].writable);
}

TEST(DfuseLayout, RefusesMalformedStrings) {
  for (const char* bad : {"", "Internal Flash", "@Internal Flash", "@x/0x08000000", "@x/08000000/04*016Kg",
                          "@x/0x08000000/04*016Kz", "@x/0x08000000/04*016Qg", "@x/0x08000000/04016Kg",
                          "@x/0xFFFFC000/04*016Kg", "@x/0x108000000/01*016Kg", "@x/0x08000000/00*016Kg"})
    EXPECT_THROW(parse_dfuse_layout(bad), Error) << bad;
}

// ---- the protocol -----------------------------------------------------------------------------------

std::string flash_error(FakeDfuseDevice& dev, const FirmwareImage& image) {
  try {
    dfu_flash(dev, image);
  } catch (const Error& e) {
    return e.what();
  }
  return "flashed";
}

TEST(DfuFlash, WritesVerifiesAndStartsTheImage) {
  FakeDfuseDevice dev;
  const FirmwareImage image = check_firmware_image(make_image(40'000), "fw.bin");  // sectors 0..2
  std::vector<std::pair<DfuPhase, std::size_t>> seen;
  const DfuFlashReport r = dfu_flash(dev, image, [&](DfuPhase p, std::size_t done, std::size_t total) {
    if (!seen.empty() && seen.back().first == p) {
      EXPECT_GE(done, seen.back().second);
    }
    EXPECT_LE(done, total);
    seen.emplace_back(p, done);
  });
  EXPECT_TRUE(dev.protocol_errors.empty()) << dev.protocol_errors.front();
  EXPECT_EQ(r.sectors_erased, 3u);
  EXPECT_EQ(dev.erases, 3u);
  EXPECT_EQ(r.blocks_written, 20u);  // ceil(40000 / 2048)
  EXPECT_EQ(r.bytes_verified, 40'000u);
  EXPECT_EQ(dev.flash(0x0800'0000, image.bytes.size()), image.bytes);
  // The rest of the last erased sector is erased; the sector after it is untouched.
  EXPECT_EQ(dev.flash_at(0x0800'0000 + 40'000), 0xFF);
  EXPECT_EQ(dev.flash_at(0x0800'BFFF), 0xFF);
  EXPECT_EQ(dev.flash_at(0x0800'C000), FakeDfuseDevice::kOldContent);
  // Every poll waited out its bwPollTimeout (the device's clock is the sum of the waits).
  EXPECT_EQ(static_cast<std::uint64_t>(r.busy.count()), dev.now_ms);
  EXPECT_EQ(dev.now_ms, 3u * 16384 / 64 + 20u * 40 + 2u);
  ASSERT_FALSE(seen.empty());
  EXPECT_EQ(seen.front(), std::make_pair(DfuPhase::kErase, std::size_t{0}));
  EXPECT_EQ(seen.back(), std::make_pair(DfuPhase::kVerify, std::size_t{40'000}));

  dfu_leave(dev);
  ASSERT_TRUE(dev.started_at.has_value());
  EXPECT_EQ(*dev.started_at, 0x0800'0000u);
  EXPECT_TRUE(dev.protocol_errors.empty());
}

TEST(DfuFlash, RecoversADeviceLeftInErrorAndCrossesSectorSizes) {
  FakeDfuseDevice dev("@Internal Flash  /0x08000000/04*016Kg,01*064Kg,07*128Kg", 1024);
  dev.enter_error(6);  // a previous session's failed write
  const FirmwareImage image = check_firmware_image(make_image(70'000, 7), "fw.bin");  // sectors 0..4
  const DfuFlashReport r = dfu_flash(dev, image);
  EXPECT_TRUE(dev.protocol_errors.empty());
  EXPECT_EQ(r.sectors_erased, 5u);
  EXPECT_EQ(r.blocks_written, 69u);
  EXPECT_EQ(dev.flash(0x0800'0000, image.bytes.size()), image.bytes);
  EXPECT_EQ(dev.flash_at(0x0802'0000), FakeDfuseDevice::kOldContent);
}

TEST(DfuFlash, ReportsTheDevicesErrorStatusAndLeavesItIdle) {
  FakeDfuseDevice dev;
  dev.fail_write_block = 4;  // the third block (blocks start at 2)
  const FirmwareImage image = check_firmware_image(make_image(20'000), "fw.bin");
  const std::string e = flash_error(dev, image);
  EXPECT_THAT(e, HasSubstr("write of block 3 of 10 at 0x08001000 failed: the device reports errPROG"));
  EXPECT_EQ(dev.state(), DfuState::kIdle);
  EXPECT_TRUE(dev.protocol_errors.empty());
  // The next attempt (the fault gone) succeeds from there.
  dev.fail_write_block.reset();
  EXPECT_EQ(flash_error(dev, image), "flashed");
  EXPECT_EQ(dev.flash(0x0800'0000, image.bytes.size()), image.bytes);
}

TEST(DfuFlash, AVerifyMismatchNamesTheAddressAndTheImageIsNotStarted) {
  FakeDfuseDevice dev;
  std::vector<std::uint8_t> bytes = make_image(10'000);
  bytes[0x1234] = 0x00;
  dev.unprogrammable_byte_at = 0x0800'1234;
  const FirmwareImage image = check_firmware_image(std::move(bytes), "fw.bin");
  EXPECT_THAT(flash_error(dev, image), HasSubstr("verify failed at 0x08001234: the flash holds 0xFF, the image 0x00"));
  EXPECT_FALSE(dev.started_at.has_value());
  EXPECT_TRUE(dev.protocol_errors.empty());
}

TEST(DfuFlash, ADeviceThatDisappearsIsReportedWithWhereItGotTo) {
  const FirmwareImage image = check_firmware_image(make_image(20'000), "fw.bin");
  for (const auto& [after, where] : std::vector<std::pair<std::size_t, std::string>>{
           {0, "disappeared during the first status request (before anything was erased)"},
           {2, "disappeared during erase of the sector at 0x08000000 (1 of 2)"},
           {20, "disappeared during write of block 4 of 10 at 0x08001800"},
           {41, "disappeared during the start of the read-back"},
           {50, "disappeared during read-back of block 4 of 10"}}) {
    FakeDfuseDevice dev;
    dev.disappear_after_requests = after;
    const std::string e = flash_error(dev, image);
    EXPECT_THAT(e, HasSubstr(where)) << after;
    EXPECT_TRUE(dev.protocol_errors.empty());
  }
  FakeDfuseDevice dev;
  dev.disappear_after_requests = 0;
  EXPECT_THROW(dfu_leave(dev), Error);  // gone before "leave" began: not a success
}

TEST(DfuFlash, ABusyDeviceIsBoundedAndAnImageThatDoesNotFitIsRefused) {
  FakeDfuseDevice busy;
  busy.busy_forever = true;
  const FirmwareImage image = check_firmware_image(make_image(20'000), "fw.bin");
  EXPECT_THAT(flash_error(busy, image), HasSubstr("stayed busy for"));
  EXPECT_LE(busy.now_ms, 10'100u);

  FakeDfuseDevice small("@Internal Flash  /0x08000000/01*016Kg");
  EXPECT_THAT(flash_error(small, image), HasSubstr("has no sector at 0x08004000"));
  EXPECT_EQ(small.requests, 0u);  // refused before anything was erased
  FakeDfuseDevice read_only("@Internal Flash  /0x08000000/04*016Ka");
  EXPECT_THAT(flash_error(read_only, image), HasSubstr("not readable, erasable and writable"));
}

}  // namespace
}  // namespace magtrack
