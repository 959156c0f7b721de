// The communication task (paper Section 8, "USB", every 10 ms): reads received bytes, assembles lines,
// parses and executes commands, and answers each with one ASCII line ("ok ..." or "err ...").
// `read` answers with the frame itself (or an "err" line); `image` with "ok image bytes=<N>" followed by
// exactly N raw bytes. Replies are written whole or not at all.
#pragma once

#include <cstddef>
#include <cstdint>

#include "app/cal_recorder.hpp"
#include "app/command_parser.hpp"
#include "app/fault_record.hpp"
#include "app/sampler.hpp"
#include "app/scheduler.hpp"
#include "hw/byte_transport.hpp"
#include "hw/clock.hpp"
#include "hw/magnetometer_array.hpp"
#include "hw/thermometer.hpp"
#include "hw/voltage_sensor.hpp"

namespace magtrack::fw::app {

struct ConsoleContext {
  hw::ByteTransport& io;
  hw::Clock& clock;
  hw::MagnetometerArray& sensors;
  Sampler& sampler;
  Scheduler& scheduler;
  Scheduler::TaskId sensor_task;
  const char* board_name;
  hw::Thermometer* thermometer = nullptr;  // optional
  CalRecorder* recorder = nullptr;         // optional (board with an EEPROM)
  hw::VoltageSensor* supply = nullptr;     // optional
  const char* reset_cause = nullptr;       // optional: why the MCU last reset (RCC_CSR)
  const FaultRecord* last_fault = nullptr; // optional: what the fault handler left before that reset
  void (*inject_fault)() = nullptr;        // optional: `fault` (debug) calls it; it does not return
  void (*enter_bootloader)() = nullptr;    // optional: `dfu` calls it; it does not return
  LinkPoller* links = nullptr;             // optional: serviced during long commands (dump, image)
};

class Console final : public Task {
 public:
  static constexpr long kDefaultRate = 100;
  // Highest rate `record` accepts: a record is an EEPROM write that blocks the loop for ~5 ms.
  static constexpr long kMaxRecordRate = 50;
  // Share of a rate-limited link (the UART) a stream may take; the rest is for replies and slack.
  static constexpr std::uint32_t kMaxLinkSharePercent = 90;
  // What a stream of k sensors at `rate` Sa/s takes, in bytes per second (ASCII: the longest lines).
  static std::uint32_t stream_bytes_per_second(std::size_t k, long rate, OutputFormat format);
  // Longest one console run spends on a dump or an image before the other tasks get their turn (the
  // task runs every 10 ms; the links are serviced between EEPROM reads all the same).
  static constexpr std::uint32_t kLongCommandStepUs = 8000;
  explicit Console(const ConsoleContext& ctx) : ctx_(ctx) {}

  void run(std::uint32_t now_ms) override { poll(now_ms); }
  // Handles every byte received so far.
  void poll(std::uint32_t now_ms);
  long rate() const { return rate_; }
  // Commands handled since boot (the power policy's sign of a host at work).
  std::uint32_t commands() const { return commands_; }

  // The actions behind commands, for the board's own use (calibration started by button P0).
  // 1..200 Sa/s; also sets the sensors' over-sampling to suit. False if a sensor refused.
  bool set_rate(long rate, std::uint32_t now_ms);
  // Starts a calibration recording at the current rate. Sends nothing itself (the board starts
  // one at power-up, when no host asked); the `record` command replies from the result.
  struct RecordStart {
    const char* error = nullptr;  // nullptr: started; else the `err` reply's text
    long number = -1;             // appended to the error when >= 0
  };
  RecordStart start_recording(std::uint32_t now_ms);
  void stop_streaming(std::uint32_t now_ms);

 private:
  void execute(const Command& c, std::uint32_t now_ms);
  void configure(const Command& c, std::uint32_t now_ms);
  void stream_command(const Command& c, std::uint32_t now_ms);
  void recording_command(const Command& c);
  void info_command(const Command& c);
  void describe_recording();
  void describe_status();
  bool refuse_for_link(long rate, OutputFormat format);  // replies the `err link` line when it refuses
  void reply(const char* text, long number = -1, bool hex = false, const char* tail = nullptr);
  bool send_line(const char* line, std::size_t n);  // false when it did not fit (nothing written)
  StepBudget step_budget() const { return {&ctx_.clock, kLongCommandStepUs, ctx_.links}; }

  ConsoleContext ctx_;
  LineAssembler lines_;
  std::uint8_t rx_[32] = {};  // bytes read from the transport, rx_[rx_pos_ .. rx_len_) not yet handled
  std::size_t rx_len_ = 0;
  std::size_t rx_pos_ = 0;
  CalDumper dumper_{ctx_.recorder};
  CalImageSender image_{ctx_.recorder};
  long rate_ = kDefaultRate;
  std::uint32_t commands_ = 0;
  // `fault` (debug) and `dfu` leave the firmware: answered first; the action comes once the reply has
  // left the transport plus one poll (the UART's last byte in its shift register), or a second after
  // the request at the latest.
  struct ExitRequest {
    void (*action)() = nullptr;  // set: requested
    std::size_t writable_when_out = 0;  // writable() once the reply is gone
    unsigned polls = 0;
    unsigned polls_drained = 0;
  } exit_;
  void request_exit(void (*action)(), const char* reply_text);
  bool exit_due();
};

}  // namespace magtrack::fw::app
