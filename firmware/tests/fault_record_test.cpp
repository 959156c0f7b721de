// The fault record that survives a reset and the RCC_CSR reset-cause decoding.
#include "app/fault_record.hpp"

#include <gtest/gtest.h>

#include <cstring>
#include <string>

namespace magtrack::fw {
namespace {

using app::FaultKind;
using app::FaultRecord;

FaultRecord sample() {
  FaultRecord r;
  r.kind = FaultKind::kBusFault;
  r.pc = 0x0800'1234;
  r.lr = 0xFFFF'FFF9;
  r.xpsr = 0x2100'0000;
  r.cfsr = 0x0000'8200;  // BFARVALID | PRECISERR
  r.bfar = 0x6000'0000;
  app::seal(r);
  return r;
}

TEST(FaultRecord, ASealedRecordIsValidAndDescribed) {
  const FaultRecord r = sample();
  EXPECT_TRUE(app::valid(r));
  char text[200];
  const std::size_t n = app::describe(r, text, sizeof text);
  ASSERT_GT(n, 0u);
  EXPECT_EQ(std::string(text, n),
            "busfault fault_pc=0x08001234 fault_lr=0xfffffff9 fault_cfsr=0x00008200 fault_hfsr=0x00000000 "
            "fault_mmfar=0x00000000 fault_bfar=0x60000000");
}

TEST(FaultRecord, ClearedOrRandomMemoryIsNoRecord) {
  FaultRecord zero;
  std::memset(static_cast<void*>(&zero), 0, sizeof zero);  // as cleared RAM
  EXPECT_FALSE(app::valid(zero));
  char text[16];
  EXPECT_EQ(std::string(text, app::describe(zero, text, sizeof text)), "none");
  FaultRecord junk;
  std::memset(static_cast<void*>(&junk), 0xA5, sizeof junk);  // as power-on garbage
  junk.magic = FaultRecord::kMagic;  // even with the magic right
  EXPECT_FALSE(app::valid(junk));
}

TEST(FaultRecord, EveryFlippedBitIsCaught) {
  const FaultRecord good = sample();
  for (std::size_t byte = 0; byte < sizeof(FaultRecord); ++byte) {
    for (int b = 0; b < 8; ++b) {
      FaultRecord r = good;
      reinterpret_cast<unsigned char*>(&r)[byte] ^= static_cast<unsigned char>(1u << b);
      EXPECT_FALSE(app::valid(r)) << "byte " << byte << " bit " << b;
    }
  }
}

TEST(FaultRecord, ADescriptionThatDoesNotFitIsNotCut) {
  char text[40];
  EXPECT_EQ(app::describe(sample(), text, sizeof text), 0u);
}

TEST(ResetCause, TheMostSpecificFlagWins) {
  using app::ResetCause;
  constexpr std::uint32_t kPin = 1u << 26, kPor = 1u << 27, kBor = 1u << 25;
  EXPECT_EQ(app::reset_cause_from_csr(kPor | kBor | kPin), ResetCause::kPowerOn);
  EXPECT_EQ(app::reset_cause_from_csr(kBor | kPin), ResetCause::kBrownOut);
  EXPECT_EQ(app::reset_cause_from_csr(kPin), ResetCause::kPin);
  EXPECT_EQ(app::reset_cause_from_csr((1u << 29) | kPin), ResetCause::kIndependentWatchdog);
  EXPECT_EQ(app::reset_cause_from_csr((1u << 28) | kPin), ResetCause::kSoftware);
  EXPECT_EQ(app::reset_cause_from_csr((1u << 30) | kPin), ResetCause::kWindowWatchdog);
  EXPECT_EQ(app::reset_cause_from_csr(1u << 31), ResetCause::kLowPower);
  EXPECT_EQ(app::reset_cause_from_csr(0), ResetCause::kUnknown);
  EXPECT_STREQ(app::reset_cause_name(ResetCause::kIndependentWatchdog), "iwdg");
  EXPECT_STREQ(app::reset_cause_name(ResetCause::kSoftware), "software");
}

}  // namespace
}  // namespace magtrack::fw
