#include "live_server.hpp"

#include <httplib.h>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <charconv>
#include <sys/socket.h>
#include <cmath>
#include <string>

namespace magtrack::live {
namespace {

// How long a stream's thread waits for a pose before it looks at the stop flag and the keep-alive.
constexpr std::chrono::milliseconds kStreamPoll{200};
// Spare worker threads beside the streams: the page, state.json and refusals are served while
// max_clients streams are open.
constexpr std::size_t kSpareWorkers = 6;

bool is_loopback_host(std::string_view host) {
  return host == "127.0.0.1" || host == "localhost" || host == "::1" || host.starts_with("127.");
}

void refuse(httplib::Response& res, int status, std::string_view why) {
  res.status = status;
  res.set_header("Connection", "close");
  res.set_content(std::string(why) + "\n", "text/plain; charset=utf-8");
}

void no_cache(httplib::Response& res) {
  res.set_header("Cache-Control", "no-store");
  res.set_header("X-Content-Type-Options", "nosniff");
}

}  // namespace

ServerOptions parse_listen_address(std::string_view spec) {
  ServerOptions o;
  std::string_view port_text = spec;
  if (const std::size_t colon = spec.rfind(':'); colon != std::string_view::npos) {
    std::string_view host = spec.substr(0, colon);
    port_text = spec.substr(colon + 1);
    if (host.size() >= 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
    else if (host.find(':') != std::string_view::npos)
      throw std::invalid_argument(fmt::format("'{}': write an IPv6 address in brackets, e.g. [::1]:8080", spec));
    if (host.empty()) throw std::invalid_argument(fmt::format("'{}': the host before ':' is empty", spec));
    o.host = std::string(host);
  }
  int port = -1;
  const auto [end, ec] = std::from_chars(port_text.data(), port_text.data() + port_text.size(), port);
  if (ec != std::errc() || end != port_text.data() + port_text.size() || port < 0 || port > 65535)
    throw std::invalid_argument(fmt::format("'{}': the port must be a number in 0..65535 (0: any free port)", spec));
  o.port = port;
  return o;
}

std::string describe_session(const Session& session, std::string_view title) {
  nlohmann::json sensors = nlohmann::json::array();
  for (const SensorPlacement& p : session.array().sensors)
    sensors.push_back({{"id", p.id},
                       {"position_mm", {p.position.x() * 1e3, p.position.y() * 1e3, p.position.z() * 1e3}}});
  const MultiTracker* multi = session.multi_tracker();
  nlohmann::json j{{"title", std::string(title)},
                   {"simulated", session.simulated()},
                   {"magnets", multi != nullptr ? multi->options().max_magnets : 1},
                   {"calibration", session.calibration_origin()},
                   {"array", {{"name", session.array().name}, {"origin", session.array_origin()}, {"sensors", sensors}}}};
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

Server::Server(const PosePublisher& publisher, std::string session_json, const ServerOptions& options)
    : publisher_(publisher), session_json_(std::move(session_json)), options_(options),
      loopback_(is_loopback_host(options.host)), http_(std::make_unique<httplib::Server>()) {
  const std::size_t workers = options_.max_clients + kSpareWorkers;
  http_->new_task_queue = [workers] { return new httplib::ThreadPool(workers); };
  http_->set_keep_alive_timeout(2);
  http_->set_read_timeout(5, 0);
  http_->set_write_timeout(static_cast<time_t>(options_.write_timeout.count()), 0);
  http_->set_payload_max_length(0);
  // SO_REUSEADDR only: a restart binds at once, but a port another program listens on stays taken
  // (httplib's default adds SO_REUSEPORT, with which a second server would silently share the port).
  http_->set_socket_options([](socket_t sock) {
    int yes = 1;
    ::setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
  });
  add_routes();
  if (options_.port == 0) {
    port_ = http_->bind_to_any_port(options_.host);
  } else {
    port_ = http_->bind_to_port(options_.host, options_.port) ? options_.port : -1;
  }
  if (port_ <= 0)
    throw std::runtime_error(fmt::format("cannot listen on {}:{} (the port is taken, or the address is not this "
                                         "machine's); choose another with --port / --serve",
                                         options_.host, options_.port));
}

Server::~Server() { stop(); }

void Server::start() {
  thread_ = std::thread([this] { http_->listen_after_bind(); });
}

void Server::stop() {
  stopping_.store(true);
  if (http_) http_->stop();
  if (thread_.joinable()) thread_.join();
}

std::string Server::url() const {
  const bool v6 = options_.host.find(':') != std::string::npos;
  return fmt::format("http://{}{}{}:{}/", v6 ? "[" : "", options_.host, v6 ? "]" : "", port_);
}

StreamCounters Server::counters() const noexcept {
  return {streams_.load(), streams_total_.load(), refused_.load(), delivered_.load(), skipped_.load(), bad_.load()};
}

bool Server::allowed_host(std::string_view host) const {
  if (!loopback_) return true;
  const std::string port = fmt::format(":{}", port_);
  for (const char* name : {"127.0.0.1", "localhost", "[::1]"})
    if (host == name || host == std::string(name) + port) return true;
  return host == options_.host + port;
}

void Server::add_routes() {
  // Read-only: GET (and HEAD) of the three paths, no body, from this machine's own names.
  http_->set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    using R = httplib::Server::HandlerResponse;
    if (req.method != "GET" && req.method != "HEAD") {
      bad_.fetch_add(1);
      res.set_header("Allow", "GET, HEAD");
      refuse(res, 405, "read-only: only GET and HEAD are served");
      return R::Handled;
    }
    if ((req.has_header("Content-Length") && req.get_header_value("Content-Length") != "0") ||
        req.has_header("Transfer-Encoding")) {
      bad_.fetch_add(1);
      refuse(res, 413, "request bodies are refused");
      return R::Handled;
    }
    if (!allowed_host(req.get_header_value("Host"))) {
      bad_.fetch_add(1);
      refuse(res, 403, "this server answers to 127.0.0.1, localhost and [::1] only");
      return R::Handled;
    }
    return R::Unhandled;
  });
  http_->set_error_handler([this](const httplib::Request&, httplib::Response& res) {
    if (res.status == 404) {
      bad_.fetch_add(1);
      res.set_content("not found: this server has /, /events and /state.json\n", "text/plain; charset=utf-8");
    }
  });
  http_->Get("/", [](const httplib::Request&, httplib::Response& res) {
    no_cache(res);
    // The page is self-contained: the policy forbids any other origin (and plugins, frames).
    res.set_header("Content-Security-Policy",
                   "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
                   "connect-src 'self'; img-src 'self' data:; base-uri 'none'; frame-ancestors 'none'");
    const std::string_view page = view_page();
    res.set_content(page.data(), page.size(), "text/html; charset=utf-8");
  });
  http_->Get("/state.json", [this](const httplib::Request&, httplib::Response& res) {
    no_cache(res);
    res.set_content(state_json(), "application/json");
  });
  http_->Get("/events", [this](const httplib::Request& req, httplib::Response& res) {
    const std::string extras = req.get_param_value("extras");
    const std::string count_text = req.get_param_value("count");
    std::uint64_t count = 0;
    if (!count_text.empty()) {
      const auto [end, ec] = std::from_chars(count_text.data(), count_text.data() + count_text.size(), count);
      if (ec != std::errc() || end != count_text.data() + count_text.size() || count == 0) {
        bad_.fetch_add(1);
        refuse(res, 400, "count: a whole number of poses, 1 or more (the stream ends after them)");
        return;
      }
    }
    open_stream(extras == "1" || extras == "true", count, res);
  });
}

void Server::open_stream(bool extras, std::uint64_t count, httplib::Response& res) {
  if (streams_.fetch_add(1) >= options_.max_clients) {
    streams_.fetch_sub(1);
    refused_.fetch_add(1);
    res.set_header("Retry-After", "5");
    refuse(res, 503, fmt::format("{} event streams are open, the most this server serves at once", options_.max_clients));
    return;
  }
  streams_total_.fetch_add(1);
  no_cache(res);
  struct State {
    PoseSubscription sub;
    std::string line, event;
    std::uint64_t skipped_reported = 0;
    std::chrono::steady_clock::time_point last_sent = std::chrono::steady_clock::now();
  };
  auto state = std::make_shared<State>(State{PoseSubscription(publisher_, extras), {}, {}});
  res.set_chunked_content_provider(
      "text/event-stream",
      [this, state, count](std::size_t, httplib::DataSink& sink) {
        while (!stopping_.load()) {
          const PoseSubscription::Next n = state->sub.next(state->line, kStreamPoll);
          if (const std::uint64_t s = state->sub.skipped(); s != state->skipped_reported) {
            skipped_.fetch_add(s - state->skipped_reported);
            state->skipped_reported = s;
          }
          if (n == PoseSubscription::Next::kClosed) {
            // The source has ended; the stream stays open (keep-alives) until the server stops, so a
            // browser keeps its picture instead of reconnecting again and again.
            std::this_thread::sleep_for(kStreamPoll);
          }
          const auto now = std::chrono::steady_clock::now();
          if (n == PoseSubscription::Next::kPose) {
            state->event.assign("data: ").append(state->line).append("\n\n");
            delivered_.fetch_add(1);
          } else if (now - state->last_sent >= options_.keepalive) {
            state->event.assign(": keep-alive\n\n");
          } else {
            continue;
          }
          state->last_sent = now;
          if (!sink.write(state->event.data(), state->event.size())) return false;  // the client is gone
          if (count != 0 && n == PoseSubscription::Next::kPose && state->sub.delivered() >= count) sink.done();
          return true;
        }
        return false;
      },
      [this, state](bool) { streams_.fetch_sub(1); });
}

std::string Server::state_json() const {
  const PublisherCounters c = publisher_.counters();
  std::string pose = "null";
  for (int attempt = 0; attempt < 4 && c.poses > 0; ++attempt) {
    const std::uint64_t newest = publisher_.published();
    if (publisher_.read(newest - 1, pose, true) == PosePublisher::Read::kPose) break;
    pose = "null";
  }
  const StreamCounters s = counters();
  const double rate = std::isfinite(c.rate_hz) ? c.rate_hz : 0.0;
  return fmt::format(
      "{{\"session\":{},\"pose\":{},\"counters\":{{\"poses\":{},\"frames_missing\":{},\"frames_rejected\":{},"
      "\"excluded_readings\":{},\"oversize\":{},\"rate_hz\":{:.2f},\"recalibrate\":{},\"ended\":{}}},"
      "\"streams\":{{\"open\":{},\"max\":{},\"opened\":{},\"refused\":{},\"delivered\":{},\"skipped\":{},"
      "\"bad_requests\":{}}}}}",
      session_json_, pose, c.poses, c.frames_missing, c.frames_rejected, c.excluded_readings, c.oversize, rate,
      c.recalibrate, c.closed, s.streams, options_.max_clients, s.streams_total, s.refused, s.delivered, s.skipped,
      s.bad_requests);
}

}  // namespace magtrack::live
