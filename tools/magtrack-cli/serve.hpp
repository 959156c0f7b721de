// `view` and `track --serve`: the live view of a run (tools/live) beside the rows. The tracking thread
// only publishes (magtrack::PosePublisher); the HTTP server's threads do the rest.
#pragma once

#include <memory>
#include <string>

#include <magtrack/pose_publisher.hpp>
#include <magtrack/session.hpp>

#include "track.hpp"

namespace magtrack::live {
class Server;
}

namespace magtrack::cli {

class LiveService {
 public:
  // Binds the server (a bad address is a UsageError, a taken port a RuntimeFailure) and prints its URL.
  // motion: the poses carry the motion filter's columns (its estimate, as the rows without a smoother).
  LiveService(const TrackConfig& config, const Session& session, bool motion = false);
  ~LiveService();
  LiveService(const LiveService&) = delete;
  LiveService& operator=(const LiveService&) = delete;

  void publish(const SessionFrame& frame, const Session& session) noexcept { publisher_.publish(frame, session); }
  // The source has ended: no more poses (the streams stay open while the server runs).
  void source_ended() noexcept { publisher_.close(); }
  // Serves until Ctrl-C or SIGTERM (an InterruptScope that hears both).
  void serve_until_interrupted();
  // Stops the server; the summary line unless quiet.
  void finish(bool quiet);

 private:
  PosePublisher publisher_;
  std::size_t max_clients_;
  std::unique_ptr<live::Server> server_;
};

}  // namespace magtrack::cli
