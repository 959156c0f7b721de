// Transports that need no hardware: spec parsing, a serial tty (a pseudo-terminal pair), a TCP client
// against a loopback server, a spawned process, and libusb with no magtrack device attached.
#include "magtrack/transports.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include "magtrack/error.hpp"

namespace magtrack {
namespace {

using ::testing::HasSubstr;
using namespace std::chrono_literals;
using Kind = TransportSpec::Kind;

std::span<const std::uint8_t> bytes_of(const std::string& s) {
  return {reinterpret_cast<const std::uint8_t*>(s.data()), s.size()};
}

// Reads until `n` bytes arrived or the stream stops giving (bounded).
std::string read_n(Transport& t, std::size_t n, ReadStatus* last = nullptr) {
  std::string out;
  std::uint8_t buf[256];
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  while (out.size() < n && std::chrono::steady_clock::now() < deadline) {
    const ReadResult r = t.read(buf, 100ms);
    out.append(reinterpret_cast<const char*>(buf), r.bytes);
    if (last != nullptr) *last = r.status;
    if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) break;
  }
  return out;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "(no error)";
}

TEST(TransportSpec, ParsesEveryForm) {
  TransportSpec s = parse_transport_spec("usb");
  EXPECT_EQ(s.kind, Kind::kUsb);
  EXPECT_EQ(s.vid, kMagtrackUsbVid);
  EXPECT_EQ(s.pid, kMagtrackUsbPid);
  EXPECT_TRUE(s.serial.empty());
  s = parse_transport_spec("usb:3A0041001851353432383931");
  EXPECT_EQ(s.serial, "3A0041001851353432383931");
  EXPECT_EQ(s.vid, kMagtrackUsbVid);
  s = parse_transport_spec("usb:0483:5740");
  EXPECT_EQ(s.vid, 0x0483);
  EXPECT_EQ(s.pid, 0x5740);
  EXPECT_TRUE(s.serial.empty());
  s = parse_transport_spec("usb:1209:4D54:ABC");
  EXPECT_EQ(s.pid, 0x4d54);
  EXPECT_EQ(s.serial, "ABC");
  s = parse_transport_spec("tty:/dev/ttyACM1");
  EXPECT_EQ(s.kind, Kind::kTty);
  EXPECT_EQ(s.path, "/dev/ttyACM1");
  EXPECT_EQ(parse_transport_spec("/dev/ttyUSB0").path, "/dev/ttyUSB0");
  s = parse_transport_spec("tcp:localhost:4321");
  EXPECT_EQ(s.kind, Kind::kTcp);
  EXPECT_EQ(s.host, "localhost");
  EXPECT_EQ(s.port, 4321);
  s = parse_transport_spec("tcp:[::1]:80");
  EXPECT_EQ(s.host, "::1");
  s = parse_transport_spec("exec:magtrack-fw-sim --sensors 0x0F --scene 'paper circle' \"a\\\"b\"");
  EXPECT_EQ(s.kind, Kind::kExec);
  EXPECT_EQ(s.args, (std::vector<std::string>{"magtrack-fw-sim", "--sensors", "0x0F", "--scene", "paper circle", "a\"b"}));
  s = parse_transport_spec("sim");
  EXPECT_EQ(s.kind, Kind::kSim);
  EXPECT_TRUE(s.args.empty());
  EXPECT_EQ(parse_transport_spec("sim:--sensors 0x03").args, (std::vector<std::string>{"--sensors", "0x03"}));
  EXPECT_EQ(parse_transport_spec("file:frames.bin").kind, Kind::kFile);
  EXPECT_EQ(parse_transport_spec("-").kind, Kind::kStdin);
  EXPECT_EQ(parse_transport_spec("rec:a.mtrec").path, "a.mtrec");
}

TEST(TransportSpec, BadSpecsSayWhatIsAccepted) {
  for (const char* bad : {"", "usb:", "usb:12345:1", "usb:1209:zz", "usb:1:2:3:4", "tty:", "tcp:host", "tcp:host:0",
                          "tcp:host:70000", "tcp::80", "exec:", "exec:'open", "file:", "bluetooth:x", "ttyACM0"}) {
    const std::string e = error_of([&] { (void)parse_transport_spec(bad); });
    EXPECT_THAT(e, HasSubstr("accepted forms")) << bad;
    EXPECT_THAT(e, HasSubstr("tcp:HOST:PORT")) << bad;
  }
}

// --- serial tty -------------------------------------------------------------------------------------

struct Pty {
  Pty() {
    master = ::posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || ::grantpt(master) != 0 || ::unlockpt(master) != 0) throw Error("no pty");
    slave_path = ::ptsname(master);
  }
  ~Pty() {
    if (master >= 0) ::close(master);
  }
  std::string read_master(std::size_t n) {
    std::string out;
    const auto deadline = std::chrono::steady_clock::now() + 5s;
    while (out.size() < n && std::chrono::steady_clock::now() < deadline) {
      pollfd p{master, POLLIN, 0};
      if (::poll(&p, 1, 100) <= 0) continue;
      char buf[256];
      const ssize_t k = ::read(master, buf, sizeof buf);
      if (k > 0) out.append(buf, static_cast<std::size_t>(k));
    }
    return out;
  }
  int master = -1;
  std::string slave_path;
};

TEST(TtyTransport, RawBytesBothWaysThroughAPseudoTerminal) {
  Pty pty;
  auto t = open_transport("tty:" + pty.slave_path);
  EXPECT_TRUE(t->writable());
  EXPECT_THAT(t->description(), HasSubstr(pty.slave_path));
  // Raw mode: CR, LF, 0xFF, ^C, ^D pass untouched in both directions.
  const std::string binary("ok\r\n\xff\x03\x04\x00\x7f" "abc", 12);
  ASSERT_EQ(::write(pty.master, binary.data(), binary.size()), static_cast<ssize_t>(binary.size()));
  const auto before = steady_now_ns();
  EXPECT_EQ(read_n(*t, binary.size()), binary);
  t->write(bytes_of(std::string("map\r\n\xff", 6)));
  EXPECT_EQ(pty.read_master(6), std::string("map\r\n\xff", 6));
  EXPECT_EQ(t->counters().bytes_read, binary.size());
  EXPECT_EQ(t->counters().bytes_written, 6u);
  // Receive times are host steady-clock times of this read.
  ::write(pty.master, "x", 1);
  std::uint8_t b = 0;
  ReadResult r{};
  for (int i = 0; i < 50 && r.bytes == 0; ++i) r = t->read({&b, 1}, 100ms);
  EXPECT_GE(r.receive_time_ns, before);
  EXPECT_LE(r.receive_time_ns, steady_now_ns());
}

TEST(TtyTransport, TimeoutThenHangUpIsADisconnect) {
  Pty pty;
  auto t = open_tty(pty.slave_path);
  std::uint8_t buf[16];
  const ReadResult quiet = t->read(buf, 20ms);
  EXPECT_EQ(quiet.status, ReadStatus::kTimeout);
  EXPECT_EQ(quiet.bytes, 0u);
  ::close(pty.master);  // the "device" goes away
  pty.master = -1;
  ReadStatus last = ReadStatus::kData;
  (void)read_n(*t, 1, &last);
  EXPECT_EQ(last, ReadStatus::kDisconnected);
  EXPECT_EQ(t->read(buf, 10ms).status, ReadStatus::kDisconnected);  // stays so, never hangs
  EXPECT_THROW(t->write(bytes_of("id\r\n")), Error);
}

TEST(TtyTransport, MissingOrWrongDeviceGivesAClearError) {
  EXPECT_THAT(error_of([] { (void)open_transport("/dev/ttyACM-magtrack-none"); }), HasSubstr("is it plugged in?"));
  EXPECT_THAT(error_of([] { (void)open_tty("/dev/null"); }), HasSubstr("not a terminal"));
  Pty pty;
  EXPECT_THAT(error_of([&] { (void)open_tty(pty.slave_path, 12345); }), HasSubstr("unsupported baud rate"));
}

// --- TCP --------------------------------------------------------------------------------------------

struct LoopbackServer {
  LoopbackServer() {
    listener = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    ::bind(listener, reinterpret_cast<sockaddr*>(&a), sizeof a);
    ::listen(listener, 1);
    socklen_t len = sizeof a;
    ::getsockname(listener, reinterpret_cast<sockaddr*>(&a), &len);
    port = ntohs(a.sin_port);
  }
  ~LoopbackServer() {
    if (peer >= 0) ::close(peer);
    if (listener >= 0) ::close(listener);
  }
  void accept_one() { peer = ::accept(listener, nullptr, nullptr); }
  int listener = -1, peer = -1;
  std::uint16_t port = 0;
};

TEST(TcpTransport, TalksToALoopbackServerAndSeesItClose) {
  LoopbackServer server;
  std::thread acceptor([&] { server.accept_one(); });
  auto t = open_transport("tcp:127.0.0.1:" + std::to_string(server.port));
  acceptor.join();
  ASSERT_GE(server.peer, 0);
  t->write(bytes_of("id\r\n"));
  char buf[16] = {};
  ASSERT_EQ(::recv(server.peer, buf, 4, MSG_WAITALL), 4);
  EXPECT_EQ(std::string(buf, 4), "id\r\n");
  const std::string reply = "ok magtrack-fw 0.1.0 sim k=8\r\n";
  ::send(server.peer, reply.data(), reply.size(), 0);
  EXPECT_EQ(read_n(*t, reply.size()), reply);
  ::close(server.peer);
  server.peer = -1;
  ReadStatus last = ReadStatus::kData;
  (void)read_n(*t, 1, &last);
  EXPECT_EQ(last, ReadStatus::kEnd);
  // Writing to a closed peer is an error, not a SIGPIPE.
  EXPECT_THROW(
      {
        for (int i = 0; i < 2000; ++i) {
          t->write(bytes_of("stop\r\n"));
          std::this_thread::sleep_for(1ms);
        }
      },
      Error);
}

TEST(TcpTransport, RefusedConnectionSaysSo) {
  LoopbackServer server;
  const std::uint16_t port = server.port;
  ::close(server.listener);  // nobody listens there now
  server.listener = -1;
  EXPECT_THAT(error_of([&] { (void)open_transport("tcp:127.0.0.1:" + std::to_string(port)); }),
              HasSubstr("connection refused"));
  EXPECT_THAT(error_of([] { (void)open_transport("tcp:no-such-host.invalid:1"); }), HasSubstr("cannot resolve"));
}

// --- zero-timeout reads (a busy-polling reader) --------------------------------------------------------

// Spins on zero-timeout reads until `n` bytes came or the stream ended (bounded); *empty counts the
// reads that found nothing.
std::string spin_n(Transport& t, std::size_t n, ReadStatus* last, std::size_t* empty) {
  std::string out;
  std::uint8_t buf[256];
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  while (out.size() < n && std::chrono::steady_clock::now() < deadline) {
    const ReadResult r = t.read(buf, 0us);
    out.append(reinterpret_cast<const char*>(buf), r.bytes);
    *last = r.status;
    if (r.bytes == 0 && r.status == ReadStatus::kTimeout) ++*empty;
    if (r.status == ReadStatus::kEnd || r.status == ReadStatus::kDisconnected) break;
  }
  return out;
}

TEST(ZeroTimeoutReads, TtySocketAndPipeNeverWaitAndTellQuietFromEnd) {
  std::uint8_t buf[16];
  {  // tty: nothing yet is a timeout, not a hang-up (its read() returns 0 for both; the poll tells them apart)
    Pty pty;
    auto t = open_tty(pty.slave_path);
    for (int i = 0; i < 100; ++i) ASSERT_EQ(t->read(buf, 0us).status, ReadStatus::kTimeout);
    ASSERT_EQ(::write(pty.master, "abc", 3), 3);
    ReadStatus last = ReadStatus::kData;
    std::size_t empty = 0;
    EXPECT_EQ(spin_n(*t, 3, &last, &empty), "abc");
    ::close(pty.master);
    pty.master = -1;
    (void)spin_n(*t, 1, &last, &empty);
    EXPECT_EQ(last, ReadStatus::kDisconnected);
  }
  {  // tcp
    LoopbackServer server;
    std::thread acceptor([&] { server.accept_one(); });
    auto t = open_transport("tcp:127.0.0.1:" + std::to_string(server.port));
    acceptor.join();
    ASSERT_GE(server.peer, 0);
    for (int i = 0; i < 100; ++i) ASSERT_EQ(t->read(buf, 0us).status, ReadStatus::kTimeout);
    std::thread sender([&] {
      std::this_thread::sleep_for(20ms);
      ::send(server.peer, "ok 1\r\n", 6, 0);
    });
    ReadStatus last = ReadStatus::kData;
    std::size_t empty = 0;
    EXPECT_EQ(spin_n(*t, 6, &last, &empty), "ok 1\r\n");
    sender.join();
    EXPECT_GT(empty, 0u);  // it spun while the sender slept
    ::close(server.peer);
    server.peer = -1;
    (void)spin_n(*t, 1, &last, &empty);
    EXPECT_EQ(last, ReadStatus::kEnd);
  }
  {  // a spawned program's pipe
    auto t = open_process({"/bin/sh", "-c", "sleep 0.05; printf 'ok done\\r\\n'"});
    ReadStatus last = ReadStatus::kData;
    std::size_t empty = 0;
    EXPECT_EQ(spin_n(*t, 100, &last, &empty), "ok done\r\n");
    EXPECT_EQ(last, ReadStatus::kEnd);
    EXPECT_GT(empty, 0u);
  }
}

// --- process ----------------------------------------------------------------------------------------

TEST(ProcessTransport, SpawnedProgramIsTheStream) {
  auto t = open_transport("exec:cat");
  t->write(bytes_of(std::string("hello\r\n\xff", 8)));
  EXPECT_EQ(read_n(*t, 8), std::string("hello\r\n\xff", 8));
  EXPECT_THAT(t->description(), HasSubstr("exec cat"));
}

TEST(ProcessTransport, ProgramThatEndsGivesEnd) {
  auto t = open_process({"/bin/sh", "-c", "printf 'ok done\\r\\n'"});
  ReadStatus last = ReadStatus::kData;
  EXPECT_EQ(read_n(*t, 100, &last), "ok done\r\n");
  EXPECT_EQ(last, ReadStatus::kEnd);
  // Its stdin goes away too (the kernel may release it a moment after stdout): EPIPE, no SIGPIPE.
  EXPECT_THROW(
      {
        for (int i = 0; i < 2000; ++i) {
          t->write(bytes_of("x\r\n"));
          std::this_thread::sleep_for(1ms);
        }
      },
      Error);
}

TEST(ProcessTransport, ClosingNeverWaitsForAProgramThatIgnoresItsStdin) {
  const auto t0 = std::chrono::steady_clock::now();
  {
    auto t = open_process({"/bin/sh", "-c", "trap '' TERM; sleep 30"});
  }  // stdin closed, then SIGTERM (ignored), then SIGKILL
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 10s);
}

TEST(ProcessTransport, MissingProgramIsAClearError) {
  EXPECT_THAT(error_of([] { (void)open_transport("exec:magtrack-no-such-program --x"); }),
              HasSubstr("cannot run 'magtrack-no-such-program'"));
  TransportOptions o;
  o.sim_program = "/nonexistent/magtrack-fw-sim";
  EXPECT_THAT(error_of([&] { (void)open_transport("sim", o); }), HasSubstr("not an executable"));
}

TEST(ProcessTransport, FindsTheSimulatorInTheBuildTree) {
  // The test binary lives in <build>/tests; the simulator in <build>/firmware-host (a build dependency).
  const std::string found = find_fw_sim();
  EXPECT_THAT(found, HasSubstr("magtrack-fw-sim"));
  EXPECT_EQ(::access(found.c_str(), X_OK), 0);
  ::setenv("MAGTRACK_FW_SIM", "/nonexistent/sim", 1);
  EXPECT_THAT(error_of([] { (void)find_fw_sim(); }), HasSubstr("MAGTRACK_FW_SIM"));
  ::unsetenv("MAGTRACK_FW_SIM");
}

TEST(OpenTransport, FileSpecsOpenTheFileTransports) {
  const std::string path = ::testing::TempDir() + "magtrack_transports_test_" + std::to_string(::getpid()) + ".bin";
  {
    FILE* f = std::fopen(path.c_str(), "wb");
    ASSERT_NE(f, nullptr);
    std::fputs("abc\xff", f);
    std::fclose(f);
  }
  auto t = open_transport("file:" + path);
  EXPECT_FALSE(t->writable());
  ReadStatus last = ReadStatus::kData;
  EXPECT_EQ(read_n(*t, 100, &last), "abc\xff");
  EXPECT_EQ(last, ReadStatus::kEnd);
  std::remove(path.c_str());
  EXPECT_THROW((void)open_transport("file:" + path), Error);               // gone now
  EXPECT_THROW((void)open_transport("rec:" + path + ".none"), Error);      // no such recording
}

// --- USB without a device ---------------------------------------------------------------------------

TEST(UsbTransport, NoDeviceAttachedIsAClearMessage) {
  // Nothing with VID:PID 1209:4d54 is attached to the machines this runs on.
  for (int i = 0; i < 3; ++i) {  // the libusb context is created and torn down each time
    const std::string e = error_of([] { (void)open_transport("usb"); });
    EXPECT_THAT(e, ::testing::AnyOf(HasSubstr("no magtrack device found"), HasSubstr("cannot initialise libusb"),
                                    HasSubstr("cannot list devices")));
    if (e.find("no magtrack device found") != std::string::npos) {
      EXPECT_THAT(e, HasSubstr("packaging/udev/70-magtrack.rules"));
    }
  }
  EXPECT_THAT(error_of([] { (void)open_transport("usb:NOSUCHSERIAL"); }), HasSubstr("usb 1209:4d54"));
  UsbOptions bad;
  bad.transfer_bytes = 100;  // not a multiple of the packet size
  EXPECT_FALSE(bad.IsValid());
  EXPECT_TRUE(UsbOptions{}.IsValid());
  TransportOptions o;
  o.usb = bad;
  EXPECT_THAT(error_of([&] { (void)open_transport("usb", o); }), HasSubstr("transfer_bytes must be a multiple of 64"));
}

TEST(ListDevices, NoMagtrackDeviceListedHere) {
  const DeviceList list = list_devices();
  for (const DeviceEntry& d : list.devices) EXPECT_NE(d.kind, DeviceEntry::Kind::kUsb) << d.spec;
  for (const DeviceEntry& d : list.devices) EXPECT_THAT(d.spec, HasSubstr("tty:/dev/ttyACM"));
}

}  // namespace
}  // namespace magtrack
