// The live view's HTTP server (cpp-httplib) over a PosePublisher: the page, the pose stream and the
// state, read-only.
//
//   GET /            the page (HTML, CSS and JS in the binary; no external reference)
//   GET /events      Server-Sent Events: one `data:` line per pose, the JSON object of a JSON Lines pose
//                    row (several magnets: MultiPoseJsonFormatter's object, the magnets as an array;
//                    `?extras=1`: with "b_uT" and "recalibrate" appended, the page's stream;
//                    `?count=N`: the stream ends after N poses, for scripts)
//   GET /state.json  the latest pose (with the extras), the counters, the streams and the session
//
// Anything else: 404; another method: 405; a bad count: 400; a request body: 413; a Host header other than the loopback
// names while bound to a loopback address: 403 (a web page elsewhere cannot reach it by DNS rebinding).
// At most max_clients event streams at once (503 beyond). A stream that cannot keep up skips poses
// (PoseSubscription; counted): the tracking thread never waits for a client.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>
#include <thread>

#include <magtrack/pose_publisher.hpp>
#include <magtrack/session.hpp>

namespace httplib {
class Server;
struct Response;
}

namespace magtrack::live {

struct ServerOptions {
  std::string host = "127.0.0.1";
  int port = 0;                    // 0: a free port (url() says which)
  std::size_t max_clients = 8;     // event streams at once
  std::chrono::milliseconds keepalive{15000};  // a comment line on a stream without poses this long
  // A client that takes no byte for this long is dropped (its stream skips poses meanwhile).
  std::chrono::seconds write_timeout{5};
};

// "[HOST:]PORT" (HOST may be a name, an IPv4 address or [IPv6]); throws std::invalid_argument naming
// what is wrong.
ServerOptions parse_listen_address(std::string_view spec);

struct StreamCounters {
  std::uint64_t streams = 0;        // open now
  std::uint64_t streams_total = 0;  // opened since the start
  std::uint64_t refused = 0;        // refused: max_clients were open
  std::uint64_t delivered = 0;      // poses sent, all streams
  std::uint64_t skipped = 0;        // poses passed over by streams that fell behind, all streams
  std::uint64_t bad_requests = 0;   // 403, 404, 405 and 413 answers
};

// What the page needs to know of the session (array, source, how many magnets it tracks), as the JSON
// object state.json carries under "session". Call before the session runs.
std::string describe_session(const Session& session, std::string_view title);

// The page served at GET / (tools/live/view.html).
std::string_view view_page();

class Server {
 public:
  // Binds (throws std::runtime_error saying why, e.g. the port is taken); serves from start().
  Server(const PosePublisher& publisher, std::string session_json, const ServerOptions& options);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  void start();  // serves on a thread of its own
  void stop();   // ends the streams and joins (also by the destructor)
  std::string url() const;
  int port() const noexcept { return port_; }
  StreamCounters counters() const noexcept;

 private:
  void add_routes();
  bool allowed_host(std::string_view host) const;
  std::string state_json() const;
  void open_stream(bool extras, std::uint64_t count, httplib::Response& response);

  const PosePublisher& publisher_;
  std::string session_json_;
  ServerOptions options_;
  bool loopback_ = true;
  int port_ = 0;
  std::unique_ptr<httplib::Server> http_;
  std::thread thread_;
  std::atomic<bool> stopping_{false};
  std::atomic<std::uint64_t> streams_{0}, streams_total_{0}, refused_{0}, delivered_{0}, skipped_{0}, bad_{0};
};

}  // namespace magtrack::live
