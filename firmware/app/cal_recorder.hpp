// Calibration recording (paper Sections 5-6): raw readings of all sensors stored in the EEPROM while
// the board is rotated on battery power, downloaded later as wire frames.
//
// EEPROM layout (little endian):
//   0   "MTCL"         magic, written last (by finish()), so an interrupted recording reads as empty
//   4   u8 version (1), u8 k, u8 sensor map, u8 range (0 = 500 uT, 1 = 200 uT)
//   8   u16 rate (Sa/s), u16 count, i16 temperature at the start (0.1 degC, INT16_MIN = unknown)
//   14  u16 reserved
//   16  count records of k * 3 int16 (sensor-map order, x y z)
// At most kMaxRecords (2000, the paper's N) records, fewer if they would not fit.
#pragma once

#include <cstddef>
#include <cstdint>

#include "hw/byte_transport.hpp"
#include "hw/eeprom.hpp"

namespace magtrack::fw::app {

struct CalHeader {
  std::uint8_t k = 0;
  std::uint8_t sensor_map = 0;
  std::uint8_t range = 0;
  std::uint16_t rate = 0;
  std::uint16_t count = 0;
  std::int16_t temperature = INT16_MIN;
};

class CalRecorder {
 public:
  static constexpr std::uint32_t kHeaderBytes = 16;
  static constexpr std::uint16_t kMaxRecords = 2000;

  explicit CalRecorder(hw::Eeprom& eeprom) : eeprom_(eeprom) {}

  // Starts a recording (invalidates the stored one).
  hw::EepromStatus begin(const CalHeader& header);
  // Appends one record of k * 3 readings. kOutOfRange when full.
  hw::EepromStatus record(const std::int16_t* xyz);
  // Writes the header, which makes the recording valid.
  hw::EepromStatus finish();
  bool recording() const { return recording_; }
  bool full() const { return header_.count >= capacity_; }
  std::uint16_t capacity() const { return capacity_; }
  std::uint16_t count() const { return header_.count; }

  // Reads the stored header; false when there is no valid recording (or the EEPROM failed).
  bool load(CalHeader& header);
  // Reads record i (k * 3 readings).
  hw::EepromStatus read_record(const CalHeader& header, std::uint16_t i, std::int16_t* xyz);

 private:
  std::uint32_t record_bytes() const { return 6u * header_.k; }

  hw::Eeprom& eeprom_;
  CalHeader header_{};
  std::uint16_t capacity_ = 0;
  bool recording_ = false;
};

// Streams a stored recording as wire frames (seq = record index mod 16384) as fast as the transport
// takes them: call step() from the console task until it returns false. A transport that disconnects
// ends the dump.
class CalDumper {
 public:
  explicit CalDumper(CalRecorder* recorder) : recorder_(recorder) {}
  bool start();  // false when there is no recorder or nothing is stored
  bool step(hw::ByteTransport& out);
  bool active() const { return active_; }
  const CalHeader& header() const { return header_; }

 private:
  CalRecorder* recorder_;
  CalHeader header_{};
  std::uint16_t next_ = 0;
  bool active_ = false;
};

}  // namespace magtrack::fw::app
