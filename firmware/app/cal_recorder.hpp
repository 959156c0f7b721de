// Calibration recording (paper Sections 5-6): raw readings of all sensors stored in the EEPROM while
// the board is rotated on battery power, downloaded later as wire frames.
//
// EEPROM layout: magtrack/cal_image.hpp (shared with the host, docs/calibration-image.md): 16-byte header
// "MTCL", version 2, k, map, range, rate, count, temperature, CRC-16; then count records of k * 3 int16.
// The magic is written last (by finish()), so an interrupted recording reads as empty. The CRC is
// updated as each record is written and stored by finish(); the EEPROM is never read back for it.
// At most kMaxRecords (2000, the paper's N) records, fewer if they would not fit.
#pragma once

#include <cstddef>
#include <cstdint>

#include "app/link_poller.hpp"
#include "hw/byte_transport.hpp"
#include "hw/clock.hpp"
#include "hw/eeprom.hpp"
#include "magtrack/cal_image.hpp"

namespace magtrack::fw::app {

using CalHeader = cal_image::Header;

// The header's range code for the sensors' full scale: the image format knows +-200 and +-500 uT.
constexpr std::uint8_t cal_range_code(std::uint16_t full_scale_ut) {
  return full_scale_ut == 200 ? cal_image::kRange200uT : cal_image::kRange500uT;
}

class CalRecorder {
 public:
  static constexpr std::uint32_t kHeaderBytes = cal_image::kHeaderBytes;
  static constexpr std::uint16_t kMaxRecords = cal_image::kMaxRecords;

  explicit CalRecorder(hw::Eeprom& eeprom) : eeprom_(eeprom) {}

  // Starts a recording (invalidates the stored one).
  hw::EepromStatus begin(const CalHeader& header);
  // Appends one record of k * 3 readings. kOutOfRange when full.
  hw::EepromStatus record(const std::int16_t* xyz);
  // Writes the header with the CRC, which makes the recording valid.
  hw::EepromStatus finish();
  bool recording() const { return recording_; }
  bool full() const { return header_.count >= capacity_; }
  std::uint16_t capacity() const { return capacity_; }
  std::uint16_t count() const { return header_.count; }

  // Reads the stored header; false when there is no valid recording (or the EEPROM failed).
  bool load(CalHeader& header);
  // Reads record i (k * 3 readings).
  hw::EepromStatus read_record(const CalHeader& header, std::uint16_t i, std::int16_t* xyz);
  // Reads n raw bytes of the stored image (header + records) from byte offset `at`.
  hw::EepromStatus read_image(std::uint32_t at, std::uint8_t* out, std::size_t n);

 private:
  std::uint32_t record_bytes() const { return 6u * header_.k; }

  hw::Eeprom& eeprom_;
  CalHeader header_{};
  std::uint16_t capacity_ = 0;
  std::uint16_t records_crc_ = cal_image::kCrcInit;  // CRC-16 of the records written so far
  bool recording_ = false;
};

// How long one step of a dump or an image may run, and what it services between its EEPROM reads:
// the links (USB would otherwise wait for the whole step) and the clock that bounds it (the other
// tasks, the watchdog's among them, run between steps). Without a clock a step ends when the
// transport is full, as before.
struct StepBudget {
  hw::Clock* clock = nullptr;
  std::uint32_t budget_us = 0;
  LinkPoller* links = nullptr;
};

// Streams a stored recording as wire frames (seq = record index mod 16384) as fast as the transport
// takes them: call step() from the console task until it returns false. A transport that disconnects
// ends the dump.
class CalDumper {
 public:
  explicit CalDumper(CalRecorder* recorder) : recorder_(recorder) {}
  bool start();  // false when there is no recorder or nothing is stored
  bool step(hw::ByteTransport& out, const StepBudget& budget = {});
  bool active() const { return active_; }
  const CalHeader& header() const { return header_; }

 private:
  CalRecorder* recorder_;
  CalHeader header_{};
  std::uint16_t next_ = 0;
  bool active_ = false;
};

// Streams the stored image (header + records, the bytes as stored) as fast as the transport takes them:
// the console's `image` command. Call step() until it returns false. A transport that disconnects ends
// it; an EEPROM read failure sends zeros for the rest (the host sees the promised byte count and a bad CRC).
class CalImageSender {
 public:
  explicit CalImageSender(CalRecorder* recorder) : recorder_(recorder) {}
  bool start();  // false when there is no recorder or nothing is stored
  bool step(hw::ByteTransport& out, const StepBudget& budget = {});
  void cancel() { active_ = false; }
  bool active() const { return active_; }
  std::uint32_t size() const { return size_; }  // bytes of the image

 private:
  CalRecorder* recorder_;
  std::uint32_t size_ = 0;
  std::uint32_t next_ = 0;
  bool failed_ = false;
  bool active_ = false;
};

}  // namespace magtrack::fw::app
