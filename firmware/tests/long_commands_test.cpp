// USB is serviced during long console commands: `dump` and `image` of a full recording (2000 records
// of 8 sensors) over the real CDC-ACM class and device core, on a fake controller whose host takes
// every IN packet whenever the links are polled. The EEPROM takes its 400 kHz bus time on the fake
// clock, so the longest time between two polls of the links is measured in that clock.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <deque>
#include <string>
#include <vector>

#include "app/cal_recorder.hpp"
#include "app/console.hpp"
#include "drivers/ist8308.hpp"
#include "drivers/usb_cdc_acm.hpp"
#include "magtrack/wire.hpp"
#include "sim/host/ram_eeprom.hpp"
#include "sim/host/sim_sensor_board.hpp"

namespace magtrack::fw {
namespace {

using Bytes = std::vector<std::uint8_t>;

// A 24M01 read or write at 400 kHz: 9 bit times per byte, plus the address phase (device address,
// two address bytes, repeated START and device address again: 4 bytes).
class TimedEeprom final : public hw::Eeprom {
 public:
  static constexpr std::uint32_t kByteUs = 23;  // 9 / 400 kHz = 22.5 us
  static constexpr std::uint32_t kAddressUs = 4 * kByteUs;
  static constexpr std::uint32_t transfer_us(std::size_t n) { return kAddressUs + static_cast<std::uint32_t>(n) * kByteUs; }

  TimedEeprom(hw::Eeprom& inner, hw::Clock& clock) : inner_(inner), clock_(clock) {}
  std::uint32_t size() const override { return inner_.size(); }
  hw::EepromStatus read(std::uint32_t addr, std::uint8_t* data, std::size_t n) override {
    if (timed) clock_.delay_us(transfer_us(n));
    longest_read = std::max(longest_read, n);
    return inner_.read(addr, data, n);
  }
  hw::EepromStatus write(std::uint32_t addr, const std::uint8_t* data, std::size_t n) override {
    return inner_.write(addr, data, n);  // the recording is made before the clock matters
  }
  bool timed = false;
  std::size_t longest_read = 0;

 private:
  hw::Eeprom& inner_;
  hw::Clock& clock_;
};

class HostController final : public hw::UsbDeviceController {
 public:
  void set_address(std::uint8_t) override {}
  void open_endpoint(std::uint8_t, hw::UsbEpType, std::uint16_t) override {}
  bool write_packet(std::uint8_t ep, const std::uint8_t* data, std::size_t n) override {
    if (pending[ep]) return false;
    pending[ep] = true;
    in[ep].push_back(Bytes(data, data + n));
    return true;
  }
  void arm_out(std::uint8_t) override {}
  void stall(std::uint8_t) override {}
  void clear_stall(std::uint8_t) override {}
  void set_pull_up(bool) override {}
  bool pending[4] = {};
  std::deque<Bytes> in[4];
};

// The board's links as a host sees them: each poll takes every IN packet the device queued (the host
// reads as fast as the bus goes) and records the time since the previous poll.
class MeasuredLinks final : public app::LinkPoller {
 public:
  MeasuredLinks(HostController& usb, drivers::UsbCdcAcm& cdc, hw::Clock& clock) : usb_(usb), cdc_(cdc), clock_(clock) {}
  void poll() override {
    const std::uint32_t now = clock_.now_us();
    longest_gap_us = std::max(longest_gap_us, now - last_us_);
    last_us_ = now;
    for (;;) {
      cdc_.poll();
      if (usb_.in[1].empty()) break;
      for (; !usb_.in[1].empty(); usb_.in[1].pop_front()) received.insert(received.end(), usb_.in[1].front().begin(), usb_.in[1].front().end());
      usb_.pending[1] = false;
      cdc_.on_in_done(1);
    }
  }
  void restart() {
    last_us_ = clock_.now_us();
    longest_gap_us = 0;
    received.clear();
  }
  std::uint32_t longest_gap_us = 0;
  Bytes received;

 private:
  HostController& usb_;
  drivers::UsbCdcAcm& cdc_;
  hw::Clock& clock_;
  std::uint32_t last_us_ = 0;
};

class LongCommands : public ::testing::Test {
 protected:
  static constexpr std::uint8_t kK = 8;
  static constexpr std::uint16_t kRecords = 2000;
  // Record i's reading j: distinct, and inside the wire format's range.
  static std::int16_t count(std::uint16_t i, std::size_t j) { return static_cast<std::int16_t>((i * 7 + j) % 8000) - 4000; }

  void SetUp() override {
    board.populate(0xFF);
    (void)sensors.init(drivers::ist8308::Range::k500uT);
    enumerate();
    app::CalHeader h;
    h.k = kK;
    h.sensor_map = 0xFF;
    h.rate = 10;
    ASSERT_EQ(recorder.begin(h), hw::EepromStatus::kOk);
    std::int16_t xyz[3 * kK];
    for (std::uint16_t i = 0; i < kRecords; ++i) {
      for (std::size_t j = 0; j < 3u * kK; ++j) xyz[j] = count(i, j);
      ASSERT_EQ(recorder.record(xyz), hw::EepromStatus::kOk);
    }
    ASSERT_EQ(recorder.finish(), hw::EepromStatus::kOk);
    timed.timed = true;
  }

  void setup_packet(std::uint8_t type, std::uint8_t req, std::uint16_t value) {
    const std::uint8_t s[8] = {type, req, static_cast<std::uint8_t>(value), static_cast<std::uint8_t>(value >> 8), 0, 0, 0, 0};
    cdc.on_setup(s);
    usb.in[0].clear();  // the status stage's zero-length packet
    usb.pending[0] = false;
    cdc.on_in_done(0);
  }
  void enumerate() {
    cdc.on_bus_reset();
    cdc.set_vbus(true);
    setup_packet(0x00, 5, 3);       // SET_ADDRESS
    setup_packet(0x00, 9, 1);       // SET_CONFIGURATION
    setup_packet(0x21, 0x22, 3);    // SET_CONTROL_LINE_STATE: DTR, the port is open
    ASSERT_TRUE(cdc.connected());
  }

  // Sends `line` and runs the board as its main loop does until `bytes` have arrived (or a bound of
  // fake time passes): the console task every 10 ms (links polled around it), the links between tasks.
  void run_command(const std::string& line, std::size_t bytes, app::Console& c) {
    links.restart();
    cdc.on_out(1, reinterpret_cast<const std::uint8_t*>(line.data()), line.size());
    for (int ms = 0; ms < 60'000 && links.received.size() < bytes; ++ms) {
      if (ms % 10 == 0) {
        links.poll();
        const std::uint32_t t0 = board.clock.now_us();
        c.poll(board.clock.now_ms());
        longest_console_us = std::max(longest_console_us, board.clock.now_us() - t0);
        links.poll();
      }
      board.clock.advance_ms(1);
      links.poll();
    }
  }

  app::ConsoleContext context(app::LinkPoller* l) {
    return app::ConsoleContext{cdc, board.clock, sensors, sampler, scheduler, 0, "sim", nullptr, &recorder, nullptr,
                               nullptr, nullptr, nullptr, nullptr, l};
  }
  std::string info_line() const { return "ok cal n=2000 k=8 map=0xFF range=500 rate=10 temp=none\r\n"; }

  sim::SimSensorBoard board;
  drivers::Ist8308Config config;
  drivers::Ist8308Array sensors{board.i2c, board.clock, config};
  HostController usb;
  drivers::UsbCdcAcm cdc{usb, "MT0001"};
  app::Sampler sampler{sensors, cdc};
  app::Scheduler scheduler{&board.clock};
  sim::RamEeprom ram{128 * 1024};
  TimedEeprom timed{ram, board.clock};
  app::CalRecorder recorder{timed};
  MeasuredLinks links{usb, cdc, board.clock};
  std::uint32_t longest_console_us = 0;
};

TEST_F(LongCommands, DumpKeepsUsbServicedAndSendsEveryRecord) {
  app::Console console(context(&links));
  const std::size_t frame = wire::frame_size(kK);
  const std::size_t total = info_line().size() + kRecords * frame;
  run_command("dump\n", total, console);
  ASSERT_EQ(links.received.size(), total);
  ASSERT_EQ(std::string(links.received.begin(), links.received.begin() + static_cast<std::ptrdiff_t>(info_line().size())), info_line());
  for (std::uint16_t i = 0; i < kRecords; ++i) {
    unsigned seq = 0;
    std::int16_t xyz[3 * kK];
    std::size_t k = 0;
    const std::uint8_t* body = links.received.data() + info_line().size() + i * frame;
    ASSERT_EQ(wire::parse_frame_body(body, frame - 1, kK, seq, xyz, k), wire::FrameStatus::kOk) << i;
    ASSERT_EQ(seq, i % 16384u);
    ASSERT_EQ(xyz[5], count(i, 5));
  }
  // The longest USB gap is one record's EEPROM read (48 bytes: 1.2 ms), not a step's.
  const std::uint32_t one_read_us = TimedEeprom::transfer_us(6u * kK);
  EXPECT_LE(links.longest_gap_us, one_read_us) << "longest gap between link polls";
  // One console run ends within its budget, plus the read under way when it ran out and the header
  // read that starts a dump.
  const std::uint32_t header_read_us = TimedEeprom::transfer_us(cal_image::kHeaderBytes);
  EXPECT_LE(longest_console_us, app::Console::kLongCommandStepUs + one_read_us + header_read_us);
}

TEST_F(LongCommands, ImageKeepsUsbServiced) {
  app::Console console(context(&links));
  const std::size_t image = cal_image::image_bytes(kK, kRecords);
  const std::string head = "ok image bytes=" + std::to_string(image) + "\r\n";
  run_command("image\n", head.size() + image, console);
  ASSERT_EQ(links.received.size(), head.size() + image);
  cal_image::Header checked;
  EXPECT_EQ(cal_image::check_image(links.received.data() + head.size(), image, checked), cal_image::ImageStatus::kOk);
  EXPECT_LE(links.longest_gap_us, TimedEeprom::transfer_us(timed.longest_read));
  // The console run: its budget, the read under way when it ran out and the start's header read.
  EXPECT_LE(longest_console_us, app::Console::kLongCommandStepUs + TimedEeprom::transfer_us(timed.longest_read) +
                                    TimedEeprom::transfer_us(cal_image::kHeaderBytes));
}

// What the test guards against: without the links in the console's context USB waits for a whole
// step (its budget; before the budget, until the 2 KB transmit buffer was full: about 45 ms).
TEST_F(LongCommands, WithoutServicingUsbWaitsForTheWholeStep) {
  app::Console console(context(nullptr));
  run_command("dump\n", info_line().size() + kRecords * wire::frame_size(kK), console);
  EXPECT_GE(links.longest_gap_us, app::Console::kLongCommandStepUs);
}

}  // namespace
}  // namespace magtrack::fw
