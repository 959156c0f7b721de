// The sensor task: turns the magnetometers' readings into frames on the byte transport.
//
// Continuous mode is pipelined: each tick reads the measurement triggered by the previous tick, sends
// it, and triggers the next one on all sensors at once, so the sensors convert while the firmware does
// everything else. A frame carries the sensors of the sensor map, in map order, with a sequence number
// that advances every sampling slot: a slot whose frame could not be made (a sensor failed) or sent
// (transport full) is counted and skipped, and the host sees the gap in the sequence.
#pragma once

#include <cstddef>
#include <cstdint>

#include "app/cal_recorder.hpp"
#include "app/scheduler.hpp"
#include "hw/byte_transport.hpp"
#include "hw/clock.hpp"
#include "hw/magnetometer_array.hpp"

namespace magtrack::fw::app {

enum class OutputFormat : std::uint8_t { kBinary, kAscii };

struct SamplerStats {
  std::uint32_t frames_sent = 0;
  std::uint32_t sensor_failures = 0;  // slots lost to a sensor error
  std::uint32_t transport_full = 0;   // slots lost because the transport had no room for the frame
  std::uint32_t clamped = 0;          // readings outside the 14-bit wire range, clamped
  std::uint32_t records = 0;          // readings stored by the calibration recorder
  std::uint32_t record_failures = 0;  // EEPROM writes that failed
  hw::MagnetometerErrors last_errors{};
};

class Sampler {
 public:
  // Longest a tick waits for a conversion that is not done yet (a tick that comes early after a late
  // one): half a slot at 200 Sa/s. More than that is left only when the over-sampling is too slow for
  // the rate, and then the slot is lost (not_ready) rather than the loop stalled.
  static constexpr std::uint32_t kMaxConversionWaitUs = 2500;
  Sampler(hw::MagnetometerArray& sensors, hw::ByteTransport& out) : sensors_(sensors), out_(out) {}

  void start();
  void stop();
  bool running() const { return running_; }
  void set_format(OutputFormat f) { format_ = f; }
  // While a recorder is set, readings go to the EEPROM instead of the transport; when it is full the
  // sampler stops and finishes the recording. nullptr returns to streaming.
  void set_recorder(CalRecorder* recorder) { recorder_ = recorder; }
  bool recording() const { return recorder_ != nullptr; }
  OutputFormat format() const { return format_; }

  // The sensor task body (period = 1 / rate).
  void tick();
  // Sampling slots the scheduler dropped (it was more than a period behind): their sequence
  // numbers are spent, so the host sees the gap.
  void skip_slots(std::uint32_t slots);
  // On-demand measurement: trigger, wait for the conversion, read, send one frame. False on failure.
  bool read_once(hw::Clock& clock);

  const SamplerStats& stats() const { return stats_; }
  unsigned next_seq() const { return seq_; }

 private:
  bool read_and_send();
  std::size_t pack(const hw::MagneticSamples& samples, std::int16_t* xyz);
  bool send(const std::int16_t* xyz, std::size_t k);
  bool store(const std::int16_t* xyz);

  hw::MagnetometerArray& sensors_;
  hw::ByteTransport& out_;
  OutputFormat format_ = OutputFormat::kBinary;
  CalRecorder* recorder_ = nullptr;
  bool running_ = false;
  bool pending_ = false;  // a measurement was triggered and not read yet
  unsigned seq_ = 0;
  SamplerStats stats_{};
};

// The sensor task: a sampler tick per run; slots the scheduler skips advance the sequence number.
class SamplerTask final : public Task {
 public:
  explicit SamplerTask(Sampler& s) : sampler_(s) {}
  void run(std::uint32_t) override { sampler_.tick(); }
  void skipped(std::uint32_t runs) override { sampler_.skip_slots(runs); }

 private:
  Sampler& sampler_;
};

}  // namespace magtrack::fw::app
