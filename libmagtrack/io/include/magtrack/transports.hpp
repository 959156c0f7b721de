// Opening a Transport (transport.hpp) from a spec string, and listing the devices that are attached.
//
// Specs (docs/devices.md):
//   usb                       the only magtrack USB device (VID:PID 1209:4d54); error if none or several
//   usb:SERIAL                the one with this serial number (the MCU unique id, hex)
//   usb:VID:PID[:SERIAL]      another VID:PID (hex), optionally one serial
//   tty:/dev/ttyACM0          a serial port (termios raw, DTR set); a bare /dev/... path means the same
//   tcp:HOST:PORT             a TCP byte stream (QEMU's -serial tcp:..., ser2net, socat); [v6addr]:PORT
//   exec:CMD ARGS...          a program's stdin/stdout (the command runs without a shell)
//   sim[:ARGS...]             magtrack-fw-sim, the firmware on a simulated board, with ARGS
//   file:PATH, -, rec:PATH    raw byte file, stdin, recording replay (open_file_transport(),
//                             magtrack/file_transport.hpp)
//
// The transports are Linux implementations (termios, poll, eventfd, posix_spawn, libusb-1.0).
#pragma once

#include "magtrack/export.hpp"

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "magtrack/file_transport.hpp"
#include "magtrack/transport.hpp"

namespace magtrack {

inline constexpr std::uint16_t kMagtrackUsbVid = 0x1209;
inline constexpr std::uint16_t kMagtrackUsbPid = 0x4d54;

struct MAGTRACK_EXPORT UsbOptions {
  std::size_t transfers = 4;            // bulk-IN transfers kept in flight
  std::size_t transfer_bytes = 4096;    // size of each (a multiple of the 64-byte packet)
  std::size_t ring_slots = 256;         // reader ring: slots of transfer_bytes each (1 MB by default)
  bool reconnect = false;               // after an unplug, wait for the same device and reopen it
  std::chrono::milliseconds reconnect_poll{250};  // how often to look for it again
  std::chrono::milliseconds write_timeout{1000};
  bool IsValid(std::string* error = nullptr) const;
};

struct MAGTRACK_EXPORT TransportOptions {
  UsbOptions usb;
  unsigned baud = 115200;                          // tty: line speed (ignored by USB CDC-ACM ports)
  std::chrono::milliseconds connect_timeout{3000};  // tcp: connect
  std::chrono::milliseconds write_timeout{2000};    // tty, tcp, exec, sim: a write that cannot finish
  // sim: where magtrack-fw-sim is; empty: next to the running program, in the build tree
  // (../firmware-host/ from tools/ or tests/), then on PATH. The environment variable
  // MAGTRACK_FW_SIM overrides the search too.
  std::string sim_program;
  FileSourceOptions file;  // file:, -, rec: pacing (magtrack/file_transport.hpp)
  bool IsValid(std::string* error = nullptr) const;
};

// The parsed form of a spec (what open_transport dispatches on).
struct MAGTRACK_EXPORT TransportSpec {
  enum class Kind : std::uint8_t { kUsb, kTty, kTcp, kExec, kSim, kFile, kStdin, kRecording };
  Kind kind = Kind::kUsb;
  std::uint16_t vid = kMagtrackUsbVid;  // usb
  std::uint16_t pid = kMagtrackUsbPid;  // usb
  std::string serial;                   // usb: empty = any
  std::string path;                     // tty, file, rec
  std::string host;                     // tcp
  std::uint16_t port = 0;               // tcp
  std::vector<std::string> args;        // exec: argv (args[0] the program); sim: the extra arguments
};

// Throws magtrack::Error for a malformed or unknown spec; the message lists the accepted forms.
MAGTRACK_EXPORT TransportSpec parse_transport_spec(std::string_view spec);
// The accepted forms, one per line (for --help texts and error messages).
MAGTRACK_EXPORT std::string transport_spec_help();

// Opens the transport a spec names. Throws magtrack::Error with what to do when it cannot
// ("no magtrack device found: is it plugged in? ...", "permission denied: ...", "connection refused").
MAGTRACK_EXPORT std::unique_ptr<Transport> open_transport(std::string_view spec, const TransportOptions& options = {});
MAGTRACK_EXPORT std::unique_ptr<Transport> open_transport(const TransportSpec& spec, const TransportOptions& options = {});

// The individual openers (open_transport calls these).
MAGTRACK_EXPORT std::unique_ptr<Transport> open_usb(std::uint16_t vid, std::uint16_t pid, const std::string& serial,
                                    const UsbOptions& options = {});
MAGTRACK_EXPORT std::unique_ptr<Transport> open_tty(const std::string& path, unsigned baud = 115200,
                                    std::chrono::milliseconds write_timeout = std::chrono::milliseconds(2000));
MAGTRACK_EXPORT std::unique_ptr<Transport> open_tcp(const std::string& host, std::uint16_t port,
                                    std::chrono::milliseconds connect_timeout = std::chrono::milliseconds(3000),
                                    std::chrono::milliseconds write_timeout = std::chrono::milliseconds(2000));
// Spawns argv[0] (looked up on PATH if it has no '/') with its stdin and stdout as the stream; its
// stderr is the caller's. It runs in its own process group. Closing the transport closes the program's
// stdin, then sends its process group SIGTERM if it has not exited within a second, SIGKILL after
// another (its output is read and dropped meanwhile, so it cannot block on a full pipe).
MAGTRACK_EXPORT std::unique_ptr<Transport> open_process(const std::vector<std::string>& argv,
                                        std::chrono::milliseconds write_timeout = std::chrono::milliseconds(2000));
// Where magtrack-fw-sim is (see TransportOptions::sim_program); throws magtrack::Error if nowhere.
MAGTRACK_EXPORT std::string find_fw_sim(const std::string& configured = {});

// An attached device, for `magtrack-cli list`.
struct MAGTRACK_EXPORT DeviceEntry {
  enum class Kind : std::uint8_t { kUsb, kTty };
  Kind kind = Kind::kUsb;
  std::string spec;         // what opens it: "usb:<serial>" or "tty:/dev/ttyACM0"
  std::uint16_t vid = 0, pid = 0;
  std::string serial;       // usb: empty if the string could not be read (see note)
  std::string product;      // usb: product string if readable
  std::uint8_t bus = 0;     // usb
  std::string port_path;    // usb: "1-2.3"
  std::string note;         // e.g. "no permission to open (see packaging/udev/70-magtrack.rules)"
};
struct MAGTRACK_EXPORT DeviceList {
  std::vector<DeviceEntry> devices;
  std::string usb_error;    // non-empty when libusb could not be used at all (then only ttys are listed)
};
// USB devices with the given VID:PID and every /dev/ttyACM* (any device: a tty does not say whose it is
// without sysfs; for ttys with a USB parent, vid/pid are filled from sysfs when readable).
MAGTRACK_EXPORT DeviceList list_devices(std::uint16_t vid = kMagtrackUsbVid, std::uint16_t pid = kMagtrackUsbPid);

}  // namespace magtrack
