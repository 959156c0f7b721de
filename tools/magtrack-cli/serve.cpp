#include "serve.hpp"

#include <fmt/format.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <stdexcept>
#include <thread>

#include <live_server.hpp>

namespace magtrack::cli {
namespace {

std::string title_of(const TrackConfig& cfg) {
  return cfg.simulate ? fmt::format("simulated {} scene", cfg.scene) : cfg.source;
}

live::ServerOptions server_options(const TrackConfig& cfg) {
  try {
    live::ServerOptions o = live::parse_listen_address(cfg.serve);
    o.max_clients = cfg.max_clients;
    return o;
  } catch (const std::invalid_argument& e) {
    throw UsageError(fmt::format("--serve/--host/--port {}", e.what()));
  }
}

}  // namespace

LiveService::LiveService(const TrackConfig& cfg, const Session& session, bool motion)
    : publisher_(session.array().size(), [&] {
        PosePublisherOptions o;
        o.no_timing = cfg.no_timing;
        o.truth = cfg.truth;
        o.motion = motion;
        o.magnets = cfg.magnets;
        return o;
      }()),
      max_clients_(cfg.max_clients) {
  const live::ServerOptions options = server_options(cfg);
  try {
    server_ = std::make_unique<live::Server>(publisher_, live::describe_session(session, title_of(cfg)), options);
  } catch (const std::runtime_error& e) {
    throw RuntimeFailure(e.what());
  }
  server_->start();
  // Always printed (also with --quiet): with port 0 it is the only way to know where to look.
  fmt::print(stderr, "magtrack-cli: live view at {} (poses: {}events, state: {}state.json)\n", server_->url(),
             server_->url(), server_->url());
  std::fflush(stderr);
}

LiveService::~LiveService() { finish(true); }

void LiveService::serve_until_interrupted() {
  // The signal handler only sets a flag; a tenth of a second is how soon Ctrl-C takes effect here.
  while (!InterruptScope::interrupted()) std::this_thread::sleep_for(std::chrono::milliseconds(100));
}

void LiveService::finish(bool quiet) {
  if (!server_) return;
  publisher_.close();
  server_->stop();
  const live::StreamCounters c = server_->counters();
  if (!quiet)
    fmt::print(stderr, "  live      {}: {} event streams, {} poses sent, {} skipped by streams that fell behind, {} "
               "refused (more than {} at once), {} bad requests\n",
               server_->url(), c.streams_total, c.delivered, c.skipped, c.refused, max_clients_, c.bad_requests);
  server_.reset();
}

}  // namespace magtrack::cli
