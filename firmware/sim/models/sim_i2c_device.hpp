// A simulated I2C slave at bit level: it watches SCL/SDA edges (START, STOP, address, data, ACK) and
// drives SDA (and SCL, when stretching) like the real thing. Subclasses supply the byte-level behaviour.
#pragma once

#include <cstdint>

namespace magtrack::fw::sim {

class SimI2cDevice {
 public:
  explicit SimI2cDevice(std::uint8_t addr7) : addr7_(addr7) {}
  virtual ~SimI2cDevice() = default;
  SimI2cDevice(const SimI2cDevice&) = delete;
  SimI2cDevice& operator=(const SimI2cDevice&) = delete;

  // Wire interface (called by SimGpioPort).
  void on_lines(bool scl, bool sda);
  void on_poll();  // the master sampled the lines: simulated time passes
  bool pulls_sda_low() const { return sda_low_; }
  bool pulls_scl_low() const { return hold_scl_forever_ || stretch_left_ > 0; }

  // Fault injection.
  void set_stretch(std::uint32_t polls) { stretch_polls_ = polls; }  // after every acknowledged byte
  void set_hold_scl(bool hold) { hold_scl_forever_ = hold; }
  void set_hold_sda(bool hold) { hold_sda_ = hold; sda_low_ = hold; }

  std::uint8_t address() const { return addr7_; }
  unsigned starts() const { return starts_; }
  unsigned stops() const { return stops_; }

 protected:
  virtual bool matches(std::uint8_t addr7) const { return addr7 == addr7_; }
  virtual bool on_address(std::uint8_t addr7, bool read) { (void)addr7; (void)read; return true; }  // false = NAK
  virtual bool on_write_byte(std::uint8_t byte) = 0;                // false = NAK
  virtual std::uint8_t on_read_byte() = 0;
  virtual void on_start() {}
  virtual void on_stop() {}

 private:
  enum class State : std::uint8_t { kIdle, kAddr, kAddrAck, kRx, kRxAck, kTx, kTxAck };
  void on_rising(bool sda);
  void on_falling();
  void drive(bool low) { sda_low_ = low || hold_sda_; }
  void begin_stretch() { stretch_left_ = stretch_polls_; }
  void load_tx();

  std::uint8_t addr7_;
  State state_ = State::kIdle;
  bool prev_scl_ = true;
  bool prev_sda_ = true;
  bool sda_low_ = false;
  bool reading_ = false;
  bool master_acked_ = false;
  unsigned bits_ = 0;
  std::uint8_t shift_ = 0;
  std::uint32_t stretch_polls_ = 0;
  std::uint32_t stretch_left_ = 0;
  bool hold_scl_forever_ = false;
  bool hold_sda_ = false;
  unsigned starts_ = 0;
  unsigned stops_ = 0;
};

}  // namespace magtrack::fw::sim
