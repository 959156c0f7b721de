// The live view's HTTP server (tools/live) end to end: a real server on a free port, real client
// sockets, poses from a real simulated Session. The stream's lines are the JSON Lines rows; state.json;
// read-only refusals (404, 405, 413, 403); the client limit; a client that reads nothing makes its
// stream skip (counted) while publishing goes on; several magnets (the magnets as an array); and
// magtrack-cli's view / track --serve, also with --magnets 2.
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <optional>
#include <cstdio>
#include <filesystem>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include <live_server.hpp>
#include <magtrack/pose_output.hpp>
#include <magtrack/pose_publisher.hpp>
#include <magtrack/session.hpp>

#include "process.hpp"

namespace magtrack {
namespace {

using namespace std::chrono_literals;

const std::string kCli = MAGTRACK_BINARY_DIR "/tools/magtrack-cli";

SessionOptions simulated(std::uint64_t frames, int magnets = 1) {
  SessionOptions o;
  o.simulation = SimulationOptions{};
  o.simulation->frames = frames;
  if (magnets > 1) {
    o.simulation->scene = magnets == 2 ? "two-magnets" : "three-magnets";
    o.magnets = magnets;
  }
  return o;
}

// Waits for `cond` (polled), at most `limit`: tests wait for what they need, bounded.
template <class F>
bool eventually(F cond, std::chrono::seconds limit = 30s) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (!cond()) {
    if (std::chrono::steady_clock::now() > end) return false;
    std::this_thread::sleep_for(2ms);
  }
  return true;
}

// A client socket: sends raw requests, reads with a deadline.
class Client {
 public:
  explicit Client(int port) {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<std::uint16_t>(port));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connected_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  }
  ~Client() { ::close(fd_); }
  bool connected() const { return connected_; }
  void send(const std::string& request) { ASSERT_EQ(::write(fd_, request.data(), request.size()), static_cast<ssize_t>(request.size())); }
  void get(const std::string& path, int port) {
    send("GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) + "\r\n\r\n");
  }
  // Reads until `done(text)` or the peer closes or the deadline; returns everything read so far.
  template <class F>
  const std::string& read_until(F done, std::chrono::seconds limit = 30s) {
    const auto end = std::chrono::steady_clock::now() + limit;
    char buf[65536];
    while (!done(text_)) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(end - std::chrono::steady_clock::now());
      if (left.count() <= 0) break;
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) break;
      const ssize_t n = ::read(fd_, buf, sizeof buf);
      if (n <= 0) {
        closed_ = true;
        break;
      }
      text_.append(buf, static_cast<std::size_t>(n));
    }
    return text_;
  }
  const std::string& read_to_close() { return read_until([](const std::string&) { return false; }, 30s); }
  bool closed() const { return closed_; }
  std::string& text() { return text_; }

 private:
  int fd_ = -1;
  bool connected_ = false, closed_ = false;
  std::string text_;
};

int status_of(const std::string& response) {
  return response.size() > 12 ? std::stoi(response.substr(9, 3)) : -1;
}
std::string body_of(const std::string& response) {
  const std::size_t p = response.find("\r\n\r\n");
  return p == std::string::npos ? std::string() : response.substr(p + 4);
}
// A whole response: the headers and Content-Length bytes of body.
bool complete_response(const std::string& t) {
  const std::size_t end = t.find("\r\n\r\n");
  if (end == std::string::npos) return false;
  const std::size_t at = t.find("Content-Length: ");
  if (at == std::string::npos || at > end) return true;
  return t.size() >= end + 4 + std::stoul(t.substr(at + 16));
}
// The `data:` payloads of an event stream's text (chunked transfer: the chunk sizes are on lines of
// their own, so only lines that start with "data: " count).
std::vector<std::string> data_lines(const std::string& text) {
  std::vector<std::string> out;
  for (std::size_t start = 0, nl; (nl = text.find('\n', start)) != std::string::npos; start = nl + 1) {
    std::string line = text.substr(start, nl - start);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.rfind("data: ", 0) == 0) out.push_back(line.substr(6));
  }
  return out;
}

// A publisher and a server over a simulated session the test steps through itself.
struct Fixture {
  explicit Fixture(std::uint64_t frames, std::size_t max_clients = 8, std::size_t slots = 256, int magnets = 1)
      : session(simulated(frames, magnets)), publisher(session.array().size(), [&] {
          PosePublisherOptions o;
          o.no_timing = true;
          o.slots = slots;
          o.magnets = magnets;
          return o;
        }()),
        server(publisher, live::describe_session(session, "test"), [&] {
          live::ServerOptions o;
          o.max_clients = max_clients;
          // The slow client's test stalls its stream for as long as tracking 40000 frames takes (over 350 s
          // under a sanitizer on a busy machine): a write time-out past any test's time-out, so the stall
          // ends only by the client reading, never by the server giving up on it.
          o.write_timeout = 3600s;
          return o;
        }()) {
    server.start();
  }
  // Publishes up to n frames; returns their JSON Lines rows (what `track --format jsonl --no-timing` writes;
  // several magnets: MultiPoseJsonFormatter's objects).
  std::vector<std::string> publish(std::size_t n) {
    PoseJsonFormatter jsonl(/*no_timing=*/true, /*truth=*/false);
    MultiPoseJsonFormatter multi(publisher.magnets(), /*no_timing=*/true, /*truth=*/false);
    std::vector<std::string> rows;
    while (rows.size() < n) {
      const SessionFrame* f = session.next();
      if (f == nullptr) break;
      publisher.publish(*f, session);
      rows.emplace_back(f->poses != nullptr ? multi.format(*f) : jsonl.format(*f));
    }
    return rows;
  }
  Session session;
  PosePublisher publisher;
  live::Server server;
};

TEST(LiveServer, ServesTheSelfContainedPage) {
  Fixture fx(10);
  Client c(fx.server.port());
  ASSERT_TRUE(c.connected());
  c.send("GET / HTTP/1.1\r\nHost: localhost:" + std::to_string(fx.server.port()) + "\r\nConnection: close\r\n\r\n");
  const std::string& r = c.read_to_close();
  EXPECT_EQ(status_of(r), 200);
  EXPECT_NE(r.find("Content-Type: text/html"), std::string::npos);
  EXPECT_NE(r.find("Content-Security-Policy: default-src 'none'"), std::string::npos);
  const std::string body = body_of(r);
  EXPECT_EQ(body.size(), live::view_page().size());
  for (const char* id : {"id=\"top\"", "id=\"side\"", "id=\"pause\"", "id=\"clear\"", "id=\"bars\"", "id=\"status\"",
                         "id=\"magnets\"", "EventSource(\"/events?extras=1\")"})
    EXPECT_NE(body.find(id), std::string::npos) << id;
  // No external reference: the only URL in it is the SVG namespace name (never fetched).
  std::size_t at = 0;
  while ((at = body.find("http", at)) != std::string::npos) {
    EXPECT_EQ(body.compare(at, 26, "http://www.w3.org/2000/svg"), 0) << body.substr(at, 60);
    at += 4;
  }
}

TEST(LiveServer, EventsAreTheJsonLinesRowsAndStateHasTheLatest) {
  Fixture fx(400, 8, /*slots=*/1024);  // the 150 poses come at once: a smaller ring would make the streams skip
  Client plain(fx.server.port()), extras(fx.server.port());
  plain.get("/events", fx.server.port());
  extras.get("/events?extras=1", fx.server.port());
  ASSERT_TRUE(eventually([&] { return fx.server.counters().streams == 2; }));
  // The streams start at the newest pose when they open: none yet, so at the first.
  const std::vector<std::string> rows = fx.publish(150);
  ASSERT_EQ(rows.size(), 150u);
  plain.read_until([](const std::string& t) { return data_lines(t).size() >= 150; });
  extras.read_until([](const std::string& t) { return data_lines(t).size() >= 150; });
  EXPECT_EQ(status_of(plain.text()), 200);
  EXPECT_NE(plain.text().find("Content-Type: text/event-stream"), std::string::npos);
  const std::vector<std::string> got = data_lines(plain.text());
  ASSERT_EQ(got.size(), 150u);
  EXPECT_EQ(got, rows);  // byte for byte the JSON Lines rows
  const std::vector<Column> columns = pose_columns(true, false);
  const std::vector<std::string> with_extras = data_lines(extras.text());
  ASSERT_EQ(with_extras.size(), 150u);
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const nlohmann::json j = nlohmann::json::parse(with_extras[i]);
    std::vector<std::string> keys;
    for (const auto& [k, v] : j.items()) keys.push_back(k);  // nlohmann sorts keys; compare as sets
    std::vector<std::string> want;
    for (const Column& c : columns) want.push_back(c.name);
    want.push_back("b_uT");
    want.push_back("recalibrate");
    std::sort(want.begin(), want.end());
    ASSERT_EQ(keys, want);
    EXPECT_EQ(j.at("seq"), nlohmann::json::parse(rows[i]).at("seq"));
    EXPECT_EQ(j.at("b_uT").size(), fx.session.array().size());
  }

  Client state(fx.server.port());
  state.send("GET /state.json HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(fx.server.port()) + "\r\nConnection: close\r\n\r\n");
  const nlohmann::json s = nlohmann::json::parse(body_of(state.read_to_close()));
  EXPECT_EQ(s.at("pose").at("seq"), nlohmann::json::parse(rows.back()).at("seq"));
  EXPECT_EQ(s.at("counters").at("poses"), 150);
  EXPECT_EQ(s.at("counters").at("ended"), false);
  EXPECT_EQ(s.at("streams").at("open"), 2);
  EXPECT_EQ(s.at("streams").at("delivered"), 300);
  EXPECT_EQ(s.at("streams").at("skipped"), 0);
  EXPECT_EQ(s.at("session").at("array").at("sensors").size(), fx.session.array().size());
  EXPECT_EQ(s.at("session").at("simulated"), true);
}

TEST(LiveServer, IsReadOnly) {
  Fixture fx(10);
  const int port = fx.server.port();
  const std::string host = "Host: 127.0.0.1:" + std::to_string(port) + "\r\n";
  struct Case {
    std::string request;
    int status;
  };
  const std::vector<Case> cases{
      {"GET /nothing-here HTTP/1.1\r\n" + host + "Connection: close\r\n\r\n", 404},
      {"GET /../etc/passwd HTTP/1.1\r\n" + host + "Connection: close\r\n\r\n", 404},
      {"POST / HTTP/1.1\r\n" + host + "Content-Length: 0\r\nConnection: close\r\n\r\n", 405},
      {"DELETE /state.json HTTP/1.1\r\n" + host + "Connection: close\r\n\r\n", 405},
      {"PUT /events HTTP/1.1\r\n" + host + "Content-Length: 3\r\n\r\nabc", 405},
      {"GET /state.json HTTP/1.1\r\n" + host + "Content-Length: 5\r\n\r\nhello", 413},
      {"GET / HTTP/1.1\r\n" + host + "Transfer-Encoding: chunked\r\n\r\n5\r\nhello\r\n0\r\n\r\n", 413},
      {"GET / HTTP/1.1\r\nHost: attacker.example:" + std::to_string(port) + "\r\nConnection: close\r\n\r\n", 403},
  };
  for (const Case& c : cases) {
    Client client(port);
    client.send(c.request);
    const std::string& r = client.read_until(complete_response);
    EXPECT_EQ(status_of(r), c.status) << c.request;
    // The client is told to close (a body left unread is never taken for the next request of a
    // well-behaved client; one that sends more gets it checked like any other request).
    EXPECT_NE(r.find("Connection: close"), std::string::npos) << c.request;
  }
  EXPECT_EQ(fx.server.counters().bad_requests, cases.size());
  const std::string allow = [&] {
    Client client(port);
    client.send("POST /events HTTP/1.1\r\n" + host + "Connection: close\r\n\r\n");
    return client.read_until(complete_response);
  }();
  EXPECT_NE(allow.find("Allow: GET, HEAD"), std::string::npos);
}

TEST(LiveServer, RefusesStreamsBeyondTheLimit) {
  Fixture fx(10, /*max_clients=*/2);
  std::optional<Client> a(std::in_place, fx.server.port());
  Client b(fx.server.port());
  a->get("/events", fx.server.port());
  b.get("/events", fx.server.port());
  ASSERT_TRUE(eventually([&] { return fx.server.counters().streams == 2; }));
  Client c(fx.server.port());
  c.get("/events", fx.server.port());
  EXPECT_EQ(status_of(c.read_until([](const std::string& t) { return t.find("\r\n\r\n") != std::string::npos; })), 503);
  EXPECT_EQ(fx.server.counters().refused, 1u);
  // The page and the state are still served while the streams are full.
  Client state(fx.server.port());
  state.send("GET /state.json HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(fx.server.port()) + "\r\nConnection: close\r\n\r\n");
  EXPECT_EQ(status_of(state.read_to_close()), 200);
  // A stream that ends frees its place.
  a.reset();
  fx.publish(3);  // the closed socket is noticed when the stream writes
  ASSERT_TRUE(eventually([&] { return fx.server.counters().streams == 1; }));
  Client d(fx.server.port());
  d.get("/events", fx.server.port());
  fx.publish(1);
  EXPECT_EQ(status_of(d.read_until([](const std::string& t) { return !data_lines(t).empty(); })), 200);
}

TEST(LiveServer, ClientThatReadsNothingSkipsPosesAndNeverHoldsPublishing) {
  Fixture fx(40000, 8, /*slots=*/64);
  Client slow(fx.server.port());
  slow.get("/events", fx.server.port());
  ASSERT_TRUE(eventually([&] { return fx.server.counters().streams == 1; }));
  // 40000 poses of some 450 bytes: far more than the sockets' buffers hold while the client reads
  // nothing. Publishing never waits for the stream (a blocked publish would hang here).
  const std::vector<std::string> rows = fx.publish(40000);
  ASSERT_EQ(rows.size(), 40000u);
  EXPECT_EQ(fx.publisher.published(), 40000u);
  fx.publisher.close();
  // Now read: the stream delivers what it could and ends at the newest pose, having skipped the rest.
  const std::string last_seq = "\"seq\":" + std::to_string(nlohmann::json::parse(rows.back()).at("seq").get<std::uint64_t>()) + ",";
  std::size_t searched = 0;  // megabytes arrive: look in the new text only
  slow.read_until([&](const std::string& t) {  // the whole event of the newest pose
    const std::size_t at = t.find(last_seq, searched);
    if (at == std::string::npos) {
      searched = t.size() > last_seq.size() ? t.size() - last_seq.size() : 0;
      return false;
    }
    return t.find("\n\n", at) != std::string::npos;
  }, 60s);
  const std::vector<std::string> got = data_lines(slow.text());
  ASSERT_FALSE(got.empty());
  EXPECT_NE(got.back().find(last_seq), std::string::npos);
  std::int64_t previous = -1;
  for (const std::string& line : got) {
    const std::int64_t seq = nlohmann::json::parse(line).at("seq").get<std::int64_t>();
    EXPECT_GT(seq, previous);
    previous = seq;
  }
  const live::StreamCounters c = fx.server.counters();
  EXPECT_GT(c.skipped, 0u);
  EXPECT_EQ(c.delivered, got.size());
  EXPECT_EQ(c.delivered + c.skipped, 40000u);
}

TEST(LiveServer, CountEndsTheStream) {
  Fixture fx(100);
  Client c(fx.server.port());
  c.get("/events?count=3", fx.server.port());
  ASSERT_TRUE(eventually([&] { return fx.server.counters().streams == 1; }));
  fx.publish(10);
  // The chunked body ends (the zero-length chunk) after the third pose.
  c.read_until([](const std::string& t) { return t.find("\r\n0\r\n\r\n") != std::string::npos; });
  EXPECT_EQ(data_lines(c.text()).size(), 3u);
  EXPECT_NE(c.text().find("\r\n0\r\n\r\n"), std::string::npos);
  for (const char* bad : {"/events?count=0", "/events?count=x", "/events?count=-1"}) {
    Client b(fx.server.port());
    b.get(bad, fx.server.port());
    EXPECT_EQ(status_of(b.read_until(complete_response)), 400) << bad;
  }
}

// Several magnets: each event is the frame's object with the magnets as an array (m1, m2: the one-magnet
// keys); the session in state.json says how many; a stream that reads late still ends at the newest pose.
TEST(LiveServer, SeveralMagnetsComeAsAnArray) {
  Fixture fx(400, 8, /*slots=*/32, /*magnets=*/2);
  Client fast(fx.server.port()), slow(fx.server.port());
  fast.get("/events?extras=1", fx.server.port());
  slow.get("/events", fx.server.port());
  ASSERT_TRUE(eventually([&] { return fx.server.counters().streams == 2; }));
  std::vector<std::string> rows;
  // In steps the fast stream keeps up with (a ring of 32); the slow one reads only at the end.
  while (rows.size() < 300) {
    const std::vector<std::string> step = fx.publish(10);
    ASSERT_EQ(step.size(), 10u);
    rows.insert(rows.end(), step.begin(), step.end());
    fast.read_until([&](const std::string& t) { return data_lines(t).size() >= rows.size(); });
  }
  const std::vector<std::string> got = data_lines(fast.text());
  ASSERT_EQ(got.size(), rows.size());
  std::size_t both_tracked = 0;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    const nlohmann::json j = nlohmann::json::parse(got[i]), row = nlohmann::json::parse(rows[i]);
    ASSERT_EQ(j.at("magnets").size(), 2u);
    EXPECT_EQ(j.at("magnets"), row.at("magnets"));
    EXPECT_EQ(j.at("seq"), row.at("seq"));
    EXPECT_EQ(j.at("b_uT").size(), fx.session.array().size());
    for (std::size_t k = 0; k < 2; ++k) {
      const nlohmann::json& m = j["magnets"][k];
      EXPECT_EQ(m.at("id"), "m" + std::to_string(k + 1));
      for (const char* key : {"x_mm", "y_mm", "z_mm", "sx_mm", "sy_mm", "sz_mm", "mx", "m_abs", "status"})
        EXPECT_TRUE(m.contains(key)) << key;
    }
    if (j["magnets"][0]["status"] == "converged" && j["magnets"][1]["status"] == "converged") ++both_tracked;
  }
  EXPECT_GT(both_tracked, rows.size() / 2);
  fx.publisher.close();
  const std::string last_seq = "\"seq\":" + std::to_string(nlohmann::json::parse(rows.back()).at("seq").get<int>()) + ",";
  slow.read_until([&](const std::string& t) { return t.find(last_seq) != std::string::npos; });
  const std::vector<std::string> slow_got = data_lines(slow.text());
  ASSERT_FALSE(slow_got.empty());
  EXPECT_EQ(slow_got.back(), rows.back());  // without extras: the formatter's object, byte for byte

  Client state(fx.server.port());
  state.send("GET /state.json HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(fx.server.port()) + "\r\nConnection: close\r\n\r\n");
  const nlohmann::json s = nlohmann::json::parse(body_of(state.read_to_close()));
  EXPECT_EQ(s.at("session").at("magnets"), 2);
  EXPECT_EQ(s.at("pose").at("seq"), nlohmann::json::parse(rows.back()).at("seq"));
  EXPECT_EQ(s.at("pose").at("magnets").size(), 2u);
  const live::StreamCounters c = fx.server.counters();
  // Each stream: every pose, sent or skipped (whether the slow one skips depends on the socket buffers;
  // ClientThatReadsNothingSkipsPosesAndNeverHoldsPublishing makes it skip).
  EXPECT_EQ(c.delivered + c.skipped, 2 * rows.size());
}

TEST(LiveServer, ListenAddresses) {
  EXPECT_EQ(live::parse_listen_address("8080").port, 8080);
  EXPECT_EQ(live::parse_listen_address("8080").host, "127.0.0.1");
  EXPECT_EQ(live::parse_listen_address("0.0.0.0:0").host, "0.0.0.0");
  EXPECT_EQ(live::parse_listen_address("[::1]:7790").host, "::1");
  for (const char* bad : {"", "x", "70000", ":80", "::1:80", "host:", "host:-1", "1.2.3.4:80x"})
    EXPECT_THROW(live::parse_listen_address(bad), std::invalid_argument) << bad;
}

// magtrack-cli: track --serve writes its rows and serves; a bad address is a usage error; a taken port
// a runtime failure; view serves until SIGINT and prints its summary.
class LiveCli : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("magtrack-live-" + std::to_string(::getpid()) + "-" + ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  // The URL the program prints first on stderr.
  std::string wait_for_url(testing::BackgroundProcess& p) {
    std::string url;
    eventually([&] {
      const std::string err = p.stderr_text();
      const std::size_t at = err.find("live view at ");
      if (at == std::string::npos) return false;
      url = err.substr(at + 13, err.find(' ', at + 13) - at - 13);
      return true;
    });
    return url;
  }
  std::filesystem::path dir_;
};

int port_of(const std::string& url) { return std::stoi(url.substr(url.rfind(':') + 1)); }

TEST_F(LiveCli, TrackServeWritesRowsAndServes) {
  testing::BackgroundProcess p({kCli, "track", "--simulate", "--realtime", "--rate", "200", "--frames", "400",
                                "--serve", "127.0.0.1:0", "-o", "poses.csv"},
                               dir_, dir_ / "out", dir_ / "err");
  const std::string url = wait_for_url(p);
  ASSERT_FALSE(url.empty()) << p.stderr_text();
  Client events(port_of(url));
  events.get("/events", port_of(url));
  events.read_until([](const std::string& t) { return data_lines(t).size() >= 5; });
  EXPECT_GE(data_lines(events.text()).size(), 5u);
  EXPECT_EQ(p.wait(60s), 0) << p.stderr_text();
  EXPECT_NE(p.stderr_text().find("  live      " + url), std::string::npos) << p.stderr_text();
  const std::string csv = testing::slurp_file(dir_ / "poses.csv");
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 401);
}

TEST_F(LiveCli, BadAddressIsAUsageErrorAndATakenPortAFailure) {
  testing::BackgroundProcess bad({kCli, "track", "--simulate", "--frames", "10", "--serve", "localhost:http", "-o", "-"},
                                 dir_, dir_ / "out", dir_ / "err");
  EXPECT_EQ(bad.wait(60s), 2);
  EXPECT_NE(bad.stderr_text().find("the port must be a number"), std::string::npos) << bad.stderr_text();

  testing::BackgroundProcess first({kCli, "view", "--simulate", "--realtime", "--port", "0", "-q"}, dir_, dir_ / "out1",
                                   dir_ / "err1");
  const std::string url = wait_for_url(first);
  ASSERT_FALSE(url.empty()) << first.stderr_text();
  testing::BackgroundProcess second({kCli, "view", "--simulate", "--port", std::to_string(port_of(url))}, dir_,
                                    dir_ / "out2", dir_ / "err2");
  EXPECT_EQ(second.wait(60s), 1);
  EXPECT_NE(second.stderr_text().find("cannot listen on 127.0.0.1:" + std::to_string(port_of(url))), std::string::npos)
      << second.stderr_text();
  ::kill(first.pid(), SIGINT);
  EXPECT_EQ(first.wait(60s), 0) << first.stderr_text();
}

// --magnets 2 with the live view (refused before): the stream's magnets are the rows' m1_ and m2_ columns
// of the same frames (the same run), the session says 2.
TEST_F(LiveCli, TrackServeWithTwoMagnets) {
  testing::BackgroundProcess p({kCli, "track", "--simulate", "--scene", "two-magnets", "--magnets", "2", "--truth",
                                "--realtime", "--rate", "200", "--frames", "400", "--no-timing", "--format", "jsonl",
                                "--serve", "127.0.0.1:0", "-o", "poses.jsonl"},
                               dir_, dir_ / "out", dir_ / "err");
  const std::string url = wait_for_url(p);
  ASSERT_FALSE(url.empty()) << p.stderr_text();
  Client events(port_of(url));
  events.get("/events?count=20", port_of(url));
  events.read_until([](const std::string& t) { return data_lines(t).size() >= 20; });
  Client state(port_of(url));
  state.send("GET /state.json HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
  const nlohmann::json s = nlohmann::json::parse(body_of(state.read_to_close()));
  EXPECT_EQ(s.at("session").at("magnets"), 2);
  EXPECT_EQ(p.wait(60s), 0) << p.stderr_text();
  const std::vector<std::string> got = data_lines(events.text());
  ASSERT_EQ(got.size(), 20u);
  std::map<std::int64_t, nlohmann::json> rows;
  for (const std::string& line : [&] {
         std::vector<std::string> lines;
         const std::string text = testing::slurp_file(dir_ / "poses.jsonl");
         for (std::size_t start = 0, nl; (nl = text.find('\n', start)) != std::string::npos; start = nl + 1)
           lines.push_back(text.substr(start, nl - start));
         return lines;
       }()) {
    const nlohmann::json row = nlohmann::json::parse(line);
    rows[row.at("seq").get<std::int64_t>()] = row;
  }
  EXPECT_EQ(rows.size(), 400u);
  for (const std::string& line : got) {
    const nlohmann::json j = nlohmann::json::parse(line);
    const nlohmann::json& row = rows.at(j.at("seq").get<std::int64_t>());
    ASSERT_EQ(j.at("magnets").size(), 2u);
    for (std::size_t k = 0; k < 2; ++k) {
      for (const auto& [key, value] : j["magnets"][k].items()) {
        if (key == "id") continue;
        EXPECT_EQ(value, row.at("m" + std::to_string(k + 1) + "_" + key)) << key;
      }
    }
    EXPECT_EQ(j.at("num_magnets"), row.at("magnets"));
    EXPECT_EQ(j.at("chi2_dof"), row.at("chi2_dof"));
  }
}

TEST_F(LiveCli, ViewKeepsServingAfterTheSourceEnds) {
  testing::BackgroundProcess p({kCli, "view", "--simulate", "--frames", "50", "--port", "0"}, dir_, dir_ / "out",
                               dir_ / "err");
  const std::string url = wait_for_url(p);
  ASSERT_FALSE(url.empty()) << p.stderr_text();
  ASSERT_TRUE(eventually([&] { return p.stderr_text().find("still serving its last pose") != std::string::npos; }))
      << p.stderr_text();
  Client state(port_of(url));
  state.send("GET /state.json HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
  const nlohmann::json s = nlohmann::json::parse(body_of(state.read_to_close()));
  EXPECT_EQ(s.at("counters").at("poses"), 50);
  EXPECT_EQ(s.at("counters").at("ended"), true);
  EXPECT_EQ(s.at("pose").at("seq"), 49);
  ::kill(p.pid(), SIGINT);
  EXPECT_EQ(p.wait(60s), 0) << p.stderr_text();
  EXPECT_NE(p.stderr_text().find("50 frames"), std::string::npos) << p.stderr_text();
  EXPECT_EQ(testing::slurp_file(dir_ / "out"), "");  // view writes no rows
}

}  // namespace
}  // namespace magtrack
