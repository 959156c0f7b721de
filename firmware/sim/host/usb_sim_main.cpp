// magtrack-usb-sim: simulated magtrack boards on an emulated USB bus, for libusb programs run under
// umockdev (Debian packages umockdev, libumockdev-dev). Each board is the whole firmware application
// (sim::HostBoard, as magtrack-fw-sim runs it) whose USB function is the firmware's real CDC-ACM class
// (drivers/usb_cdc_acm), attached to a simulated host port (sim/host/usb_host_port). This program:
//   1. creates a umockdev test bed (a private /sys and /dev) and, for each board, enumerates it as
//      Linux's hub driver would and adds it to the test bed's sysfs with the descriptors it answered;
//   2. serves usbdevfs ioctls on each /dev/bus/usb/001/NNN (GET_CAPABILITIES, CLAIM/RELEASEINTERFACE,
//      GETDRIVER, SUBMITURB, REAPURB[NDELAY], DISCARDURB) from the URB model of sim/host/usb_host_port;
//   3. prints "UMOCKDEV_DIR=<dir>" on stdout once everything is in place, then runs the boards in real
//      time until SIGTERM/SIGINT. SIGUSR1 unplugs the first board still plugged (its pending URBs
//      complete with -ENODEV, new ones fail, and it leaves sysfs with a "remove" uevent).
// Run a libusb program against it with: UMOCKDEV_DIR=<dir> umockdev-wrapper magtrack-cli list
//
// The device node of an emulated device is a plain file, so poll() always reports it ready and
// libusb's event loop asks REAPURBNDELAY in a tight loop: an empty reap is answered after at most
// kEmptyReapWaitMs (or as soon as an URB completes) instead of at once, which keeps that loop from
// eating a core without delaying any completion.
#include <glib-unix.h>
#include <sys/ioctl.h>
#include <linux/usbdevice_fs.h>
#include <umockdev.h>

#include <CLI/CLI.hpp>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <map>
#include <sys/wait.h>
#include <memory>
#include <string>
#include <vector>

#include "drivers/usb_cdc_acm.hpp"
#include "sim/host/host_board.hpp"
#include "sim/host/library_feed.hpp"
#include "sim/host/usb_host_port.hpp"

namespace {

using namespace magtrack::fw;

constexpr unsigned kEmptyReapWaitMs = 2;
constexpr std::uint32_t kMaxStepMs = 200;  // a host that falls behind slows the boards down
constexpr std::chrono::milliseconds kMaxTickWork{2};

struct Options {
  std::vector<std::string> command;  // after --: run on the bus, then end with its exit status
  int devices = 1;
  std::uint64_t seed = 1;
  double speed = 1.0;
};

// One simulated board and its place on the emulated bus.
struct Board {
  Board(std::string serial_number, int device_number, std::uint64_t seed)
      : serial(std::move(serial_number)), devnum(device_number), feed(sim::LibraryFeed::paper_circle(seed)),
        host(cdc, feed.buses(), feed, board_options()) {}

  static sim::HostBoardOptions board_options() {
    sim::HostBoardOptions o;
    o.usb_power = true;
    o.thermometer = true;
    o.temperature_c = 25.0;
    return o;
  }

  std::string serial;
  int devnum;
  sim::UsbHostPort port{cdc};
  drivers::UsbCdcAcm cdc{port, serial.c_str()};
  sim::LibraryFeed feed;
  sim::HostBoard host;
  std::string syspath, devnode;
  bool plugged = true;
};

// An URB as its submitter sees it: the umockdev views of its struct and buffer in the client's memory.
struct ClientUrb {
  UMockdevIoctlData* urb = nullptr;     // struct usbdevfs_urb
  UMockdevIoctlData* buffer = nullptr;  // its buffer (null for a zero-length URB)
};

// One open file descriptor of a device node. The bus holds a reference to its umockdev client until
// the connection is closed (polled: umockdev 0.17 never emits client-vanished), so the client is never
// destroyed with its connection open.
struct Client {
  UMockdevIoctlClient* ref = nullptr;
  Board* board = nullptr;
  std::unique_ptr<sim::UrbQueue> urbs;
  std::map<std::uint64_t, ClientUrb> in_flight;  // by the URB's address in the client
  std::uint32_t claimed = 0;                     // interface bit mask
  UMockdevIoctlClient* parked_reap = nullptr;    // a reap waiting for an URB
  std::uint64_t parked_deadline_ms = 0;          // 0: a blocking REAPURB (no deadline)
};

class UsbBus {
 public:
  explicit UsbBus(const Options& o) : options_(o), start_(std::chrono::steady_clock::now()) {}
  ~UsbBus();
  UsbBus(const UsbBus&) = delete;
  UsbBus& operator=(const UsbBus&) = delete;

  bool start(std::string& why);
  void tick();
  void unplug_next();
  std::string dir() const;
  bool has_clients() const { return !clients_.empty(); }
  void print_devices() const {
    for (const auto& b : boards_) std::printf("device %s serial %s\n", b->devnode.c_str(), b->serial.c_str());
  }
  // Forgets the clients whose connection is closed (their program closed the device or ended).
  void forget_closed();

 private:
  // umockdev emits these in a thread of its own: each is handed to the main loop (post), where the
  // boards run, so all state is touched by one thread only.
  enum class Event { kConnected, kIoctl };
  struct Posted {
    UsbBus* bus;
    UMockdevIoctlClient* client;  // a reference held until it is handled
    Event event;
  };
  static gboolean on_ioctl(UMockdevIoctlBase*, UMockdevIoctlClient* client, gpointer self);
  static void on_connected(UMockdevIoctlBase*, UMockdevIoctlClient* client, gpointer self);
  static void post(gpointer self, UMockdevIoctlClient* client, Event event);
  static gboolean run_posted(gpointer posted);
  void forget(UMockdevIoctlClient* client);

  bool add_to_sysfs(Board& b, const std::vector<std::uint8_t>& descriptors, std::string& why);
  bool add_root_hub(std::string& why);
  Client& client_for(UMockdevIoctlClient* c);
  void handle(UMockdevIoctlClient* c);
  void submit(Client& cl, UMockdevIoctlClient* c, UMockdevIoctlData* arg);
  void discard(Client& cl, UMockdevIoctlClient* c, UMockdevIoctlData* arg);
  void reap_or_park(Client& cl, UMockdevIoctlClient* c, bool wait);
  bool complete_reap(Client& cl, UMockdevIoctlClient* c);
  void claim(Client& cl, UMockdevIoctlClient* c, UMockdevIoctlData* arg, bool take);
  void service_parked(std::uint64_t now_ms);
  std::uint64_t now_ms() const {
    return static_cast<std::uint64_t>(
        std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now() - start_).count());
  }

  Options options_;
  std::chrono::steady_clock::time_point start_;
  UMockdevTestbed* testbed_ = nullptr;
  UMockdevIoctlBase* handler_ = nullptr;
  std::vector<std::unique_ptr<Board>> boards_;
  std::map<UMockdevIoctlClient*, Client> clients_;
  double board_debt_ms_ = 0.0;
  std::uint64_t last_tick_ms_ = 0;
  std::uint32_t board_ms_ = 0;
};

UsbBus::~UsbBus() {
  // A program killed while one of its threads waited for an answer leaves a connection umockdev never
  // closes (the answer cannot be written, and it stops reading): such clients are left as they are,
  // the process is ending anyway.
  forget_closed();
  if (handler_ != nullptr) g_object_unref(handler_);
  if (testbed_ != nullptr) g_object_unref(testbed_);  // removes the test bed's directory
}

std::string UsbBus::dir() const {
  gchar* d = umockdev_testbed_get_root_dir(testbed_);
  std::string s = d;
  g_free(d);
  return s;
}

std::string hex(const std::vector<std::uint8_t>& bytes) {
  std::string s;
  char b[3];
  for (std::uint8_t x : bytes) {
    std::snprintf(b, sizeof b, "%02x", x);
    s += b;
  }
  return s;
}

bool UsbBus::add_root_hub(std::string& why) {
  // A USB 2.0 root hub (1d6b:0002) as the boards' parent, so the port path reads 1-N.
  const std::vector<std::uint8_t> hub = {
      18, 1, 0x00, 0x02, 9, 0, 1, 64, 0x6b, 0x1d, 0x02, 0x00, 0x00, 0x06, 3, 2, 1, 1,  // device
      9, 2, 25, 0, 1, 1, 0, 0xE0, 0,                                                   // configuration
      9, 4, 0, 0, 1, 9, 0, 0, 0,                                                       // interface: hub
      7, 5, 0x81, 3, 4, 0, 12};                                                        // status endpoint
  const std::string record = "P: /devices/usb1\nN: bus/usb/001/001\nE: SUBSYSTEM=usb\nE: DEVTYPE=usb_device\n"
                             "E: DEVNAME=/dev/bus/usb/001/001\nE: BUSNUM=001\nE: DEVNUM=001\nE: DRIVER=usb\n"
                             "A: busnum=1\\n\nA: devnum=1\\n\nA: speed=480\\n\nA: bConfigurationValue=1\\n\n"
                             "H: descriptors=" + hex(hub) + "\n";
  GError* error = nullptr;
  if (!umockdev_testbed_add_from_string(testbed_, record.c_str(), &error)) {
    why = std::string("cannot add the root hub: ") + (error != nullptr ? error->message : "?");
    g_clear_error(&error);
    return false;
  }
  return true;
}

bool UsbBus::add_to_sysfs(Board& b, const std::vector<std::uint8_t>& descriptors, std::string& why) {
  char devnum[4];
  std::snprintf(devnum, sizeof devnum, "%03d", b.devnum);
  const int port_number = b.devnum - 1;
  b.devnode = std::string("/dev/bus/usb/001/") + devnum;
  b.syspath = "/sys/devices/usb1/1-" + std::to_string(port_number);
  // The ioctl handler goes first, so the node is served from the moment it appears.
  GError* error = nullptr;
  if (!umockdev_testbed_attach_ioctl(testbed_, b.devnode.c_str(), handler_, &error)) {
    why = std::string("cannot serve ") + b.devnode + ": " + (error != nullptr ? error->message : "?");
    g_clear_error(&error);
    return false;
  }
  const std::string record = "P: /devices/usb1/1-" + std::to_string(port_number) + "\nN: bus/usb/001/" + devnum +
                             "\nE: SUBSYSTEM=usb\nE: DEVTYPE=usb_device\nE: DEVNAME=" + b.devnode +
                             "\nE: BUSNUM=001\nE: DEVNUM=" + devnum + "\nE: DRIVER=usb\nA: busnum=1\\n\nA: devnum=" +
                             std::to_string(b.devnum) + "\\n\nA: speed=12\\n\nA: bConfigurationValue=1\\n\n" +
                             "A: serial=" + b.serial + "\\n\nH: descriptors=" + hex(descriptors) + "\n";
  if (!umockdev_testbed_add_from_string(testbed_, record.c_str(), &error)) {
    why = std::string("cannot add ") + b.syspath + ": " + (error != nullptr ? error->message : "?");
    g_clear_error(&error);
    return false;
  }
  return true;
}

bool UsbBus::start(std::string& why) {
  testbed_ = umockdev_testbed_new();
  handler_ = umockdev_ioctl_base_new();
  g_signal_connect(handler_, "handle-ioctl", G_CALLBACK(&UsbBus::on_ioctl), this);
  g_signal_connect(handler_, "client-connected", G_CALLBACK(&UsbBus::on_connected), this);
  if (!add_root_hub(why)) return false;
  for (int i = 0; i < options_.devices; ++i) {
    char serial[32];
    std::snprintf(serial, sizeof serial, "5349%020d", i + 1);  // 24 hex digits, like the MCU's unique id
    auto b = std::make_unique<Board>(serial, i + 2, options_.seed + static_cast<std::uint64_t>(i) * 1000);
    b->cdc.set_vbus(true);
    b->host.step(1);  // power-up
    std::vector<std::uint8_t> descriptors;
    if (!b->port.enumerate(static_cast<std::uint8_t>(b->devnum), descriptors, why)) {
      why = "board " + std::to_string(i + 1) + ": enumeration failed: " + why;
      return false;
    }
    if (!add_to_sysfs(*b, descriptors, why)) return false;
    boards_.push_back(std::move(b));
  }
  board_ms_ = 1;
  last_tick_ms_ = now_ms();
  return true;
}

// ---- usbdevfs ---------------------------------------------------------------------------------------

Client& UsbBus::client_for(UMockdevIoctlClient* c) {
  auto it = clients_.find(c);
  if (it != clients_.end()) return it->second;
  Client& cl = clients_[c];
  cl.ref = static_cast<UMockdevIoctlClient*>(g_object_ref(c));
  const std::string node = umockdev_ioctl_client_get_devnode(c);
  for (auto& b : boards_)
    if (b->devnode == node) cl.board = b.get();
  if (cl.board != nullptr) cl.urbs = std::make_unique<sim::UrbQueue>(cl.board->port);
  return cl;
}

gboolean UsbBus::on_ioctl(UMockdevIoctlBase*, UMockdevIoctlClient* client, gpointer self) {
  post(self, client, Event::kIoctl);
  return TRUE;  // answered later, from the main loop (umockdev_ioctl_client_complete is thread-safe)
}

void UsbBus::on_connected(UMockdevIoctlBase*, UMockdevIoctlClient* client, gpointer self) {
  post(self, client, Event::kConnected);
}

void UsbBus::post(gpointer self, UMockdevIoctlClient* client, Event event) {
  auto* p = new Posted{static_cast<UsbBus*>(self), static_cast<UMockdevIoctlClient*>(g_object_ref(client)), event};
  // Always through the queue, never at once (as g_main_context_invoke would from the loop's own thread):
  // completing a request can make umockdev read and emit the client's next one on the spot, which must
  // not run inside the handling of the last.
  // Above the tick's priority: GLib dispatches only the most urgent ready sources, and under a slow host
  // (a sanitizer build beside other work) the 1 ms tick is due again before it ends, so requests of a
  // lower priority (an idle source's) would never be answered.
  GSource* source = g_idle_source_new();
  g_source_set_priority(source, G_PRIORITY_HIGH);
  g_source_set_callback(source, &UsbBus::run_posted, p, nullptr);
  g_source_attach(source, nullptr);
  g_source_unref(source);
}

gboolean UsbBus::run_posted(gpointer posted) {
  const std::unique_ptr<Posted> p(static_cast<Posted*>(posted));
  switch (p->event) {
    case Event::kConnected:  // a new open()
      (void)p->bus->client_for(p->client);
      break;
    case Event::kIoctl:
      p->bus->handle(p->client);
      break;
  }
  g_object_unref(p->client);
  return G_SOURCE_REMOVE;
}

// Drops a client's state: its URBs (their submitter is gone) and a reap it was waiting in.
void UsbBus::forget(UMockdevIoctlClient* client) {
  const auto it = clients_.find(client);
  if (it == clients_.end()) return;
  for (auto& [tag, u] : it->second.in_flight) {
    if (u.buffer != nullptr) g_object_unref(u.buffer);
    g_object_unref(u.urb);
  }
  if (it->second.parked_reap != nullptr) g_object_unref(it->second.parked_reap);
  UMockdevIoctlClient* ref = it->second.ref;
  clients_.erase(it);
  g_object_unref(ref);
}

void UsbBus::handle(UMockdevIoctlClient* c) {
  Client& cl = client_for(c);
  const gulong request = umockdev_ioctl_client_get_request(c);
  UMockdevIoctlData* arg = umockdev_ioctl_client_get_arg(c);
  if (cl.board == nullptr) {
    umockdev_ioctl_client_complete(c, -1, ENODEV);
    return;
  }
  const bool gone = cl.urbs->unplugged();
  switch (request) {
    case USBDEVFS_GET_CAPABILITIES: {
      UMockdevIoctlData* caps = umockdev_ioctl_data_resolve(arg, 0, sizeof(guint32), nullptr);
      guint32 v = USBDEVFS_CAP_NO_PACKET_SIZE_LIM | USBDEVFS_CAP_REAP_AFTER_DISCONNECT;
      umockdev_ioctl_data_update(caps, 0, reinterpret_cast<guint8*>(&v), sizeof v);
      g_object_unref(caps);
      umockdev_ioctl_client_complete(c, 0, 0);
      return;
    }
    case USBDEVFS_GETDRIVER:  // no kernel driver bound to any interface
      umockdev_ioctl_client_complete(c, -1, gone ? ENODEV : ENODATA);
      return;
    case USBDEVFS_CLAIMINTERFACE:
    case USBDEVFS_RELEASEINTERFACE:
      if (gone) umockdev_ioctl_client_complete(c, -1, ENODEV);
      else claim(cl, c, arg, request == USBDEVFS_CLAIMINTERFACE);
      return;
    case USBDEVFS_SUBMITURB:
      submit(cl, c, arg);
      return;
    case USBDEVFS_DISCARDURB:
      discard(cl, c, arg);
      return;
    case USBDEVFS_REAPURB:
    case USBDEVFS_REAPURBNDELAY:
      reap_or_park(cl, c, request == USBDEVFS_REAPURB);
      return;
    default:
      std::fprintf(stderr, "magtrack-usb-sim: %s: unsupported ioctl 0x%lx\n", cl.board->devnode.c_str(), request);
      umockdev_ioctl_client_complete(c, -1, ENOTTY);
      return;
  }
}

void UsbBus::claim(Client& cl, UMockdevIoctlClient* c, UMockdevIoctlData* arg, bool take) {
  UMockdevIoctlData* d = umockdev_ioctl_data_resolve(arg, 0, sizeof(unsigned int), nullptr);
  unsigned int itf = 0;
  std::memcpy(&itf, d->data, sizeof itf);
  g_object_unref(d);
  if (itf >= 32) {
    umockdev_ioctl_client_complete(c, -1, EINVAL);
    return;
  }
  const std::uint32_t bit = 1u << itf;
  if (take) {
    for (const auto& [other, ocl] : clients_) {
      if (other != c && ocl.board == cl.board && (ocl.claimed & bit) != 0) {
        umockdev_ioctl_client_complete(c, -1, EBUSY);  // another program has it, as usbfs says
        return;
      }
    }
    cl.claimed |= bit;
  } else {
    cl.claimed &= ~bit;
  }
  umockdev_ioctl_client_complete(c, 0, 0);
}

void UsbBus::submit(Client& cl, UMockdevIoctlClient* c, UMockdevIoctlData* arg) {
  UMockdevIoctlData* urb_data = umockdev_ioctl_data_resolve(arg, 0, sizeof(usbdevfs_urb), nullptr);
  usbdevfs_urb head{};
  std::memcpy(&head, urb_data->data, sizeof head);
  const std::uint64_t tag = urb_data->client_addr;
  if (head.buffer_length < 0 || head.buffer_length > 1 << 20) {
    g_object_unref(urb_data);
    umockdev_ioctl_client_complete(c, -1, EINVAL);
    return;
  }
  UMockdevIoctlData* buffer = nullptr;
  if (head.buffer_length > 0)
    buffer = umockdev_ioctl_data_resolve(urb_data, G_STRUCT_OFFSET(usbdevfs_urb, buffer),
                                         static_cast<gsize>(head.buffer_length), nullptr);
  sim::UrbQueue::Urb u;
  u.tag = tag;
  u.type = static_cast<sim::UrbQueue::Type>(head.type);
  u.endpoint = head.endpoint;
  if (buffer != nullptr) u.data.assign(buffer->data, buffer->data + head.buffer_length);
  const int err = cl.urbs->submit(std::move(u));
  if (err != 0) {
    if (buffer != nullptr) g_object_unref(buffer);
    g_object_unref(urb_data);
    umockdev_ioctl_client_complete(c, -1, err);
    return;
  }
  cl.in_flight[tag] = ClientUrb{urb_data, buffer};
  umockdev_ioctl_client_complete(c, 0, 0);
}

void UsbBus::discard(Client& cl, UMockdevIoctlClient* c, UMockdevIoctlData* arg) {
  std::uint64_t tag = 0;
  std::memcpy(&tag, arg->data, sizeof tag);  // the argument is the URB's address itself
  if (cl.urbs->discard(tag)) umockdev_ioctl_client_complete(c, 0, 0);
  else umockdev_ioctl_client_complete(c, -1, EINVAL);
}

// Completes the reap `c` with the oldest completed URB: its status, length and bytes go back into the
// client's URB, and the client's pointer is set to it. False when there is none.
bool UsbBus::complete_reap(Client& cl, UMockdevIoctlClient* c) {
  auto done = cl.urbs->reap();
  if (!done) return false;
  const auto it = cl.in_flight.find(done->tag);
  if (it == cl.in_flight.end()) return complete_reap(cl, c);  // its submitter is gone
  ClientUrb u = it->second;
  cl.in_flight.erase(it);
  const bool in = done->type == sim::UrbQueue::Type::kControl ? (done->data.size() >= 8 && (done->data[0] & 0x80) != 0)
                                                              : (done->endpoint & 0x80) != 0;
  if (in && u.buffer != nullptr && !done->data.empty())
    umockdev_ioctl_data_update(u.buffer, 0, done->data.data(), static_cast<gint>(done->data.size()));
  const int status = done->status;
  const int actual = static_cast<int>(done->actual);
  umockdev_ioctl_data_update(u.urb, G_STRUCT_OFFSET(usbdevfs_urb, status),
                             reinterpret_cast<guint8*>(const_cast<int*>(&status)), sizeof status);
  umockdev_ioctl_data_update(u.urb, G_STRUCT_OFFSET(usbdevfs_urb, actual_length),
                             reinterpret_cast<guint8*>(const_cast<int*>(&actual)), sizeof actual);
  UMockdevIoctlData* ptr = umockdev_ioctl_data_resolve(umockdev_ioctl_client_get_arg(c), 0, sizeof(void*), nullptr);
  umockdev_ioctl_data_set_ptr(ptr, 0, u.urb);
  g_object_unref(ptr);
  if (u.buffer != nullptr) g_object_unref(u.buffer);
  g_object_unref(u.urb);
  umockdev_ioctl_client_complete(c, 0, 0);
  return true;
}

void UsbBus::reap_or_park(Client& cl, UMockdevIoctlClient* c, bool wait) {
  if (complete_reap(cl, c)) return;
  if (cl.urbs->unplugged() && cl.urbs->pending() == 0) {
    umockdev_ioctl_client_complete(c, -1, ENODEV);
    return;
  }
  // Held until answered: umockdev drops its own reference once this handler returns.
  cl.parked_reap = static_cast<UMockdevIoctlClient*>(g_object_ref(c));
  cl.parked_deadline_ms = wait ? 0 : now_ms() + kEmptyReapWaitMs;
}

void UsbBus::service_parked(std::uint64_t now) {
  for (auto& [c, cl] : clients_) {
    if (cl.parked_reap == nullptr) continue;
    UMockdevIoctlClient* parked = cl.parked_reap;
    cl.parked_reap = nullptr;  // before it is answered: the answer lets the client send its next request
    if (complete_reap(cl, parked)) {
      g_object_unref(parked);
    } else if (cl.parked_deadline_ms != 0 && now >= cl.parked_deadline_ms) {
      umockdev_ioctl_client_complete(parked, -1, cl.urbs->unplugged() ? ENODEV : EAGAIN);
      g_object_unref(parked);
    } else {
      cl.parked_reap = parked;
    }
  }
}

void UsbBus::forget_closed() {
  for (auto it = clients_.begin(); it != clients_.end();) {
    UMockdevIoctlClient* c = it->first;
    ++it;
    if (!umockdev_ioctl_client_get_connected(c)) forget(c);
  }
}

// ---- time -------------------------------------------------------------------------------------------

void UsbBus::tick() {
  const std::uint64_t now = now_ms();
  board_debt_ms_ += static_cast<double>(now - last_tick_ms_) * options_.speed;
  last_tick_ms_ = now;
  if (board_debt_ms_ > kMaxStepMs) board_debt_ms_ = kMaxStepMs;
  const auto steps = static_cast<std::uint32_t>(board_debt_ms_);
  board_debt_ms_ -= steps;
  // At most kMaxTickWork of boards per tick, the rest left for the next: a slow host (two boards in a
  // sanitizer build) lets the boards fall behind the wall clock instead of holding up every usbfs answer
  // for a long burst of board time.
  const auto work_end = std::chrono::steady_clock::now() + kMaxTickWork;
  std::uint32_t done = 0;
  for (; done < steps && (done == 0 || std::chrono::steady_clock::now() < work_end); ++done) {
    ++board_ms_;
    for (auto& b : boards_)
      if (b->plugged) b->host.step(board_ms_);
  }
  board_debt_ms_ += steps - done;
  // The firmware's main loop polls its USB class; the host controller moves what is queued.
  for (auto& b : boards_) {
    if (!b->plugged) continue;
    for (int i = 0; i < 64; ++i) {
      b->cdc.poll();
      for (auto& [c, cl] : clients_)
        if (cl.board == b.get()) cl.urbs->pump();
    }
  }
  service_parked(now);
  forget_closed();
}

void UsbBus::unplug_next() {
  for (auto& b : boards_) {
    if (!b->plugged) continue;
    b->plugged = false;
    for (auto& [c, cl] : clients_)
      if (cl.board == b.get()) cl.urbs->unplug();
    service_parked(now_ms());
    const std::string devpath = b->syspath;
    umockdev_testbed_uevent(testbed_, devpath.c_str(), "remove");
    umockdev_testbed_remove_device(testbed_, devpath.c_str());
    std::printf("unplugged %s serial %s\n", b->devnode.c_str(), b->serial.c_str());
    std::fflush(stdout);
    return;
  }
}

Options parse_options(int argc, char** argv) {
  Options o;
  CLI::App app{"Simulated magtrack boards on an emulated USB bus, for libusb programs under umockdev-wrapper"};
  app.add_option("--devices", o.devices, "boards on the bus, each with its own serial number")->check(CLI::Range(1, 8));
  app.add_option("--seed", o.seed, "sensor errors and noise of board 1 (board k: seed + 1000 (k - 1))");
  app.add_option("--speed", o.speed, "board time per wall-clock time")->check(CLI::Range(0.1, 100.0));
  app.add_option("command", o.command,
                 "after --: a program to run on the bus (under the umockdev preload, UMOCKDEV_DIR set); the "
                 "bus then ends with its exit status")
      ->expected(0, -1);
  app.footer("Without a command the bus runs until SIGTERM or Ctrl-C; SIGUSR1 unplugs the first board still on it.\n"
             "Example: magtrack-usb-sim --devices 2 -- magtrack-cli list\n");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    std::exit(app.exit(e));
  }
  return o;
}

// Runs `command` on the bus: under the umockdev preload, with the test bed's UMOCKDEV_DIR (and ASan's
// link-order check off, which would refuse the preload for a sanitizer build). When it ends the loop
// quits with its exit status (128 + N for signal N, as a shell says). False if it cannot start.
struct CommandEnd {
  GMainLoop* loop;
  int* exit_code;
};

bool start_command(const std::vector<std::string>& command, const std::string& dir, GMainLoop* loop, int& exit_code) {
  gchar** env = g_get_environ();
  const gchar* preload = g_environ_getenv(env, "LD_PRELOAD");
  const std::string preloads = std::string("libumockdev-preload.so.0") + (preload != nullptr ? std::string(":") + preload : "");
  env = g_environ_setenv(env, "LD_PRELOAD", preloads.c_str(), TRUE);
  env = g_environ_setenv(env, "UMOCKDEV_DIR", dir.c_str(), TRUE);
  const gchar* asan = g_environ_getenv(env, "ASAN_OPTIONS");
  const std::string asan_options = (asan != nullptr && *asan != '\0' ? std::string(asan) + ":" : "") + "verify_asan_link_order=0";
  env = g_environ_setenv(env, "ASAN_OPTIONS", asan_options.c_str(), TRUE);
  std::vector<gchar*> argv;
  for (const std::string& a : command) argv.push_back(const_cast<gchar*>(a.c_str()));
  argv.push_back(nullptr);
  GPid pid = 0;
  GError* error = nullptr;
  const gboolean ok = g_spawn_async(nullptr, argv.data(), env,
                                    static_cast<GSpawnFlags>(G_SPAWN_SEARCH_PATH | G_SPAWN_DO_NOT_REAP_CHILD |
                                                             G_SPAWN_CHILD_INHERITS_STDIN),
                                    nullptr, nullptr, &pid, &error);
  g_strfreev(env);
  if (!ok) {
    std::fprintf(stderr, "magtrack-usb-sim: error: cannot run %s: %s\n", command.front().c_str(),
                 error != nullptr ? error->message : "?");
    g_clear_error(&error);
    return false;
  }
  g_child_watch_add(
      pid,
      +[](GPid child, gint status, gpointer data) {
        auto* end = static_cast<CommandEnd*>(data);
        *end->exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
        g_spawn_close_pid(child);
        g_main_loop_quit(end->loop);
        delete end;
      },
      new CommandEnd{loop, &exit_code});
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = parse_options(argc, argv);
  UsbBus bus(o);
  std::string why;
  if (!bus.start(why)) {
    std::fprintf(stderr, "magtrack-usb-sim: error: %s\n", why.c_str());
    return 1;
  }
  GMainLoop* loop = g_main_loop_new(nullptr, FALSE);
  int exit_code = 0;
  if (o.command.empty()) {
    bus.print_devices();
    std::printf("UMOCKDEV_DIR=%s\n", bus.dir().c_str());
    std::fflush(stdout);
  } else if (!start_command(o.command, bus.dir(), loop, exit_code)) {
    return 1;
  }
  const auto quit = +[](gpointer l) -> gboolean {
    g_main_loop_quit(static_cast<GMainLoop*>(l));
    return G_SOURCE_REMOVE;
  };
  g_unix_signal_add(SIGTERM, quit, loop);
  g_unix_signal_add(SIGINT, quit, loop);
  g_unix_signal_add(
      SIGUSR1,
      +[](gpointer b) -> gboolean {
        static_cast<UsbBus*>(b)->unplug_next();
        return G_SOURCE_CONTINUE;
      },
      &bus);
  g_timeout_add(
      1,
      +[](gpointer b) -> gboolean {
        static_cast<UsbBus*>(b)->tick();
        return G_SOURCE_CONTINUE;
      },
      &bus);
  g_main_loop_run(loop);
  g_main_loop_unref(loop);
  // Programs that just closed the device are forgotten before the test bed goes (umockdev reports a
  // connection destroyed while open otherwise).
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(1);
  for (bus.forget_closed(); bus.has_clients() && std::chrono::steady_clock::now() < end; bus.forget_closed())
    if (!g_main_context_iteration(nullptr, FALSE)) g_usleep(1000);
  return exit_code;
}
