// DeviceClient end to end: against a scripted peer on a real TCP loopback connection (replies amid
// frames, look-alike frames, timeouts, garbage, late replies, the image download contract), and
// against the real firmware console in magtrack-fw-sim through the sim: process transport.
#include "magtrack/device_client.hpp"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <functional>
#include <future>
#include <memory>
#include <optional>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "magtrack/calibration_file.hpp"
#include "magtrack/frame_decoder.hpp"
#include "magtrack/transports.hpp"
#include "magtrack/wire.hpp"

namespace magtrack {
namespace {

using ::testing::HasSubstr;
using namespace std::chrono_literals;

std::string frame(unsigned seq, std::vector<std::int16_t> xyz) {
  std::uint8_t buf[wire::frame_size(wire::kMaxSensors)];
  const std::size_t n = wire::encode_frame(seq, xyz.data(), xyz.size() / 3, buf, sizeof buf);
  if (n == 0) throw Error("test frame out of range");
  return std::string(reinterpret_cast<const char*>(buf), n);
}

// A device stand-in on a loopback TCP socket: for every command line it receives, `script` returns
// the bytes to send back (frames, replies, anything).
class ScriptedPeer {
 public:
  using Script = std::function<std::string(const std::string& line)>;
  explicit ScriptedPeer(Script script) : script_(std::move(script)) {
    listener_ = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ::bind(listener_, reinterpret_cast<sockaddr*>(&a), sizeof a);
    ::listen(listener_, 1);
    socklen_t len = sizeof a;
    ::getsockname(listener_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this] { serve(); });
  }
  ~ScriptedPeer() {
    stop_ = true;
    ::shutdown(listener_, SHUT_RDWR);
    if (peer_ >= 0) ::shutdown(peer_, SHUT_RDWR);
    thread_.join();
    if (peer_ >= 0) ::close(peer_);
    ::close(listener_);
  }
  std::string spec() const { return "tcp:127.0.0.1:" + std::to_string(port_); }
  std::vector<std::string> lines() {
    std::lock_guard<std::mutex> l(mutex_);
    return lines_;
  }
  void close_connection() { ::shutdown(peer_, SHUT_RDWR); }
  // Replies handed to the socket so far (on loopback they are then in the client's receive queue).
  int replies_sent() const { return replies_sent_.load(); }

 private:
  void serve() {
    peer_ = ::accept(listener_, nullptr, nullptr);
    if (peer_ < 0) return;
    std::string pending;
    char buf[256];
    while (!stop_) {
      const ssize_t n = ::recv(peer_, buf, sizeof buf, 0);
      if (n <= 0) return;
      pending.append(buf, static_cast<std::size_t>(n));
      for (std::size_t end; (end = pending.find("\r\n")) != std::string::npos;) {
        const std::string line = pending.substr(0, end);
        pending.erase(0, end + 2);
        {
          std::lock_guard<std::mutex> l(mutex_);
          lines_.push_back(line);
        }
        const std::string out = script_(line);
        if (out == "<close>") {
          ::shutdown(peer_, SHUT_RDWR);
          return;
        }
        if (!out.empty() && ::send(peer_, out.data(), out.size(), MSG_NOSIGNAL) < 0) return;
        ++replies_sent_;
      }
    }
  }

  Script script_;
  int listener_ = -1, peer_ = -1;
  std::uint16_t port_ = 0;
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::atomic<int> replies_sent_{0};
  std::mutex mutex_;
  std::vector<std::string> lines_;
};

// Collects what the client passes on and decodes it like a stream consumer would.
struct Collected {
  std::string bytes;
  std::vector<RawFrame> frames;
  FrameDecoder decoder{DecoderOptions{0, 0, true}};  // what the client passes on starts at a boundary
  void attach(DeviceClient& c) {
    c.set_stream_sink([this](std::span<const std::uint8_t> b, std::uint64_t t) {
      bytes.append(reinterpret_cast<const char*>(b.data()), b.size());
      decoder.feed(b, [this](const RawFrame& f) { frames.push_back(f); }, [](const SequenceGap&) {}, t);
    });
  }
};

TEST(DeviceClientScripted, ReplyIsFoundAmidFramesAndLookAlikeFramesStayFrames) {
  // A frame whose first bytes spell "err " (seq 4793 -> word 0x6572, x = -1776 -> word 0x7220): it ends in
  // 0xFF before any "\r\n", so it is a frame.
  const std::string look_alike = frame(4793, {-1776, 5, -5});
  ASSERT_EQ(look_alike.substr(0, 4), "err ");
  const std::string f1 = frame(1, {1, 2, 3}), f2 = frame(2, {-8192, 8191, 0}), f3 = frame(3, {4, 5, 6});
  ScriptedPeer peer([&](const std::string& line) -> std::string {
    if (line == "rate 50") return f1 + look_alike + f2 + "ok rate 50\r\n" + f3;
    return "err unknown command\r\n";
  });
  auto t = open_transport(peer.spec());
  DeviceClient client(*t);
  Collected got;
  got.attach(client);
  EXPECT_EQ(client.set_rate(50), 50u);
  EXPECT_EQ(got.bytes, f1 + look_alike + f2);  // everything before the reply, exactly
  EXPECT_EQ(got.frames.size(), 3u);
  EXPECT_EQ(client.counters().frames_passed, 3u);
  // f3 arrived after the reply; the next command drains it to the sink first.
  try {
    client.command("bogus");
    ADD_FAILURE() << "no DeviceError";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.reason(), "unknown command");
    EXPECT_EQ(e.command(), "bogus");
  }
  EXPECT_EQ(got.bytes, f1 + look_alike + f2 + f3);
  ASSERT_EQ(got.frames.size(), 4u);
  EXPECT_EQ(got.frames.back().count(0, 2), 6);
  EXPECT_EQ(peer.lines(), (std::vector<std::string>{"rate 50", "bogus"}));
}

TEST(DeviceClientScripted, EveryReplyParses) {
  ScriptedPeer peer([](const std::string& line) -> std::string {
    if (line == "id") return "ok magtrack-fw 0.1.0 stm32f405 k=8\r\n";
    if (line == "map") return "ok map 0x3D k=5\r\n";
    if (line == "status") return "ok status frames=12 sensor_failures=1 transport_full=2 clamped=3 last_errors=0x04 rate=100\r\n";
    if (line == "temp") return "ok temp -3.5\r\n";
    if (line == "supply") return "ok supply 3712 mV\r\n";
    if (line == "record") return "ok record capacity 2000\r\n";
    if (line == "cal") return "ok cal n=1234 k=8 map=0xFF range=200 rate=10 temp=-15\r\n";
    if (line == "range 500") return "ok range 500\r\n";
    if (line == "filter 2") return "ok filter 2\r\n";
    if (line == "osr 16") return "ok osr 16\r\n";
    if (line == "start") return "ok start\r\n";
    if (line == "stop") return "ok stop\r\n";
    if (line == "ascii") return "ok ascii\r\n";
    if (line == "binary") return "ok binary\r\n";
    return "err unknown command\r\n";
  });
  auto t = open_transport(peer.spec());
  DeviceClient client(*t);
  const DeviceIdentity id = client.identify();
  EXPECT_EQ(id.firmware, "magtrack-fw");
  EXPECT_EQ(id.version, "0.1.0");
  EXPECT_EQ(id.board, "stm32f405");
  EXPECT_EQ(id.num_sensors, 8u);
  const DeviceSensorMap m = client.sensor_map();
  EXPECT_EQ(m.map, 0x3Du);
  EXPECT_EQ(m.num_sensors, 5u);
  const DeviceStatus s = client.status();
  EXPECT_EQ(s.frames, 12u);
  EXPECT_EQ(s.sensor_failures, 1u);
  EXPECT_EQ(s.transport_full, 2u);
  EXPECT_EQ(s.clamped, 3u);
  EXPECT_EQ(s.last_errors, 4u);
  EXPECT_EQ(s.rate, 100u);
  EXPECT_FALSE(s.overruns.has_value()) << "an older firmware's reply has no such key";
  EXPECT_DOUBLE_EQ(client.temperature_c(), -3.5);
  EXPECT_DOUBLE_EQ(client.supply_volts(), 3.712);
  EXPECT_EQ(client.start_recording(), 2000u);
  const auto cal = client.calibration_status();
  ASSERT_TRUE(cal.has_value());
  EXPECT_EQ(cal->count, 1234u);
  EXPECT_EQ(cal->num_sensors, 8u);
  EXPECT_EQ(cal->map, 0xFFu);
  EXPECT_EQ(cal->range_ut, 200u);
  EXPECT_EQ(cal->rate, 10u);
  ASSERT_TRUE(cal->temperature_c.has_value());
  EXPECT_DOUBLE_EQ(*cal->temperature_c, -1.5);
  EXPECT_EQ(client.set_range(500), 500u);
  EXPECT_EQ(client.set_filter(2), 2u);
  EXPECT_EQ(client.set_oversampling(16), 16u);
  client.start();
  client.stop();
  client.set_ascii();
  client.set_binary();
}

TEST(DeviceClientScripted, ReplyParsersRejectWhatTheFirmwareNeverSends) {
  EXPECT_THROW(parse_identity_reply("other-fw 1 x k=1"), Error);
  EXPECT_THROW(parse_identity_reply("magtrack-fw 0.1.0 sim"), Error);
  EXPECT_THROW(parse_map_reply("map 0x3D k=4"), Error);  // popcount disagrees
  EXPECT_THROW(parse_map_reply("map zz k=1"), Error);
  EXPECT_THROW(parse_status_reply("status frames=1"), Error);
  // recording=: absent from older firmware (unknown), else 0 or 1.
  const std::string st = "status frames=1 sensor_failures=0 transport_full=0 clamped=0 last_errors=0x00 rate=10";
  EXPECT_FALSE(parse_status_reply(st).recording.has_value());
  EXPECT_EQ(parse_status_reply(st + " recording=1").recording, std::optional<bool>(true));
  EXPECT_EQ(parse_status_reply(st + " recording=0").recording, std::optional<bool>(false));
  EXPECT_THROW(parse_status_reply(st + " recording=2"), Error);
  EXPECT_THROW(parse_status_reply("status frames=1 sensor_failures=0 transport_full=0 clamped=0 last_errors=0x00 "
                                  "rate=1 overruns=x"),
               Error);
  const DeviceStatus timing = parse_status_reply(
      "status frames=1 sensor_failures=0 transport_full=0 clamped=0 last_errors=0x00 rate=200 overruns=8 "
      "worst_task_us=391 data_overruns=2");
  EXPECT_EQ(timing.overruns, 8u);
  EXPECT_EQ(timing.worst_task_us, 391u);
  EXPECT_EQ(timing.data_overruns, 2u);
  EXPECT_THROW(parse_cal_reply("cal n=1 k=1 map=0x01 range=300 rate=1 temp=none"), Error);
  EXPECT_THROW(parse_cal_reply("cal n=1 k=1 map=0x01 range=500 rate=1"), Error);
  const CalibrationStatus none = parse_cal_reply("cal n=0 k=3 map=0x07 range=500 rate=10 temp=none");
  EXPECT_FALSE(none.temperature_c.has_value());
  EXPECT_EQ(none.count, 0u);
  EXPECT_DOUBLE_EQ(*parse_cal_reply("cal n=1 k=1 map=0x01 range=500 rate=1 temp=235").temperature_c, 23.5);
}

TEST(DeviceClientScripted, SilenceGarbageAndDisconnectAreClearErrors) {
  ScriptedPeer peer([](const std::string& line) -> std::string {
    if (line == "id") return "";                                  // never answers
    if (line == "map") return std::string(10000, 'x');            // garbage, no terminator
    if (line == "scan") return "<close>";                         // goes away
    return {};
  });
  auto t = open_transport(peer.spec());
  DeviceClientOptions o;
  o.reply_timeout = 200ms;
  DeviceClient client(*t, o);
  try {
    client.identify();
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("no reply to 'id' within 200 ms"));
    EXPECT_THAT(e.what(), HasSubstr("nothing arrived"));
  }
  try {
    client.sensor_map();
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("no reply to 'map'"));
    EXPECT_THAT(e.what(), HasSubstr("unrecognised bytes"));
  }
  EXPECT_GE(client.counters().garbage_bytes, 8192u);
  try {
    client.scan();
    ADD_FAILURE();
  } catch (const Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("the stream ended while waiting for the reply to 'scan'"));
  }
}

TEST(DeviceClientScripted, LateReplyIsNotTakenForTheNextOne) {
  // The peer answers `status` only once the client has given up on it, and `map` is sent only once that
  // late line is queued (events, not durations), so the client's drain before `map` always meets it,
  // whatever the machine's load.
  std::promise<void> client_gave_up;
  std::shared_future<void> gave_up = client_gave_up.get_future().share();
  ScriptedPeer peer([gave_up](const std::string& line) -> std::string {
    if (line == "status") {
      gave_up.wait();
      return "ok status frames=1 sensor_failures=0 transport_full=0 clamped=0 last_errors=0x00 rate=1\r\n";
    }
    if (line == "map") return "ok map 0x01 k=1\r\n";
    return {};
  });
  auto t = open_transport(peer.spec());
  DeviceClientOptions o;
  o.reply_timeout = 1s;
  DeviceClient client(*t, o);
  EXPECT_THROW(client.status(), Error);
  client_gave_up.set_value();
  const auto deadline = std::chrono::steady_clock::now() + 30s;  // the late line is queued before `map` goes out
  while (peer.replies_sent() < 1 && std::chrono::steady_clock::now() < deadline) std::this_thread::yield();
  ASSERT_GE(peer.replies_sent(), 1) << "the peer never sent its late status reply";
  EXPECT_EQ(client.sensor_map().map, 1u);  // the late status line was drained, not parsed as map's
  EXPECT_EQ(client.counters().stale_replies, 1u);
}

TEST(DeviceClientScripted, ImageDownloadTakesExactlyTheAnnouncedBytes) {
  std::string image;
  for (int i = 0; i < 5000; ++i) image += static_cast<char>((i * 37) % 256);  // includes 0xFF, \r, \n
  image += "\r\nok stop\r\n\xff";
  const std::string after = frame(9, {1, 1, 1});
  ScriptedPeer peer([&](const std::string& line) -> std::string {
    if (line == "stop") return "ok stop\r\n";
    if (line == "image") return "ok image bytes=" + std::to_string(image.size()) + "\r\n" + image + after;
    return "err unknown command\r\n";
  });
  auto t = open_transport(peer.spec());
  DeviceClient client(*t);
  Collected got;
  got.attach(client);
  std::vector<std::pair<std::size_t, std::size_t>> progress;
  const std::vector<std::uint8_t> bytes =
      client.download_image([&](std::size_t done, std::size_t total) { progress.emplace_back(done, total); });
  EXPECT_EQ(std::string(bytes.begin(), bytes.end()), image);
  ASSERT_GE(progress.size(), 2u);
  EXPECT_EQ(progress.front().first, 0u);
  EXPECT_EQ(progress.back().first, image.size());
  for (std::size_t i = 1; i < progress.size(); ++i) {
    EXPECT_GT(progress[i].first, progress[i - 1].first);
    EXPECT_EQ(progress[i].second, image.size());
  }
  client.stop();  // the frame that followed the image is stream data, drained to the sink first
  EXPECT_EQ(got.bytes, after);
  EXPECT_EQ(got.frames.size(), 1u);
  EXPECT_EQ(peer.lines(), (std::vector<std::string>{"stop", "image", "stop"}));
}

TEST(DeviceClientScripted, ImageErrorsTruncationAndAbsurdSizes) {
  int images = 0;
  ScriptedPeer peer([&](const std::string& line) -> std::string {
    if (line == "stop") return "ok stop\r\n";
    if (line != "image") return "err unknown command\r\n";
    ++images;
    if (images == 1) return "err image: no recording\r\n";
    if (images == 2) return "ok image bytes=99999999\r\n";
    if (images == 3) return "ok image bytes=abc\r\n";
    return "ok image bytes=1000\r\n" + std::string(400, 'z');  // then silence
  });
  auto t = open_transport(peer.spec());
  DeviceClientOptions o;
  o.reply_timeout = 300ms;
  DeviceClient client(*t, o);
  try {
    client.download_image();
    ADD_FAILURE();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.reason(), "image: no recording");
  }
  EXPECT_THAT([&] { client.download_image(); }, ::testing::ThrowsMessage<Error>(HasSubstr("more than the")));
  EXPECT_THAT([&] { client.download_image(); }, ::testing::ThrowsMessage<Error>(HasSubstr("unexpected reply")));
  EXPECT_THAT([&] { client.download_image(); },
              ::testing::ThrowsMessage<Error>(HasSubstr("stalled: 400 of 1000 bytes")));
}

// --- DeviceStream: replies taken out of a streaming byte stream -------------------------------------

// A device in memory that answers DeviceStream's start-up commands at once and, once started, hands out a
// fixed stream cut into reads at the given lengths (the rest in one read), then ends. Commands sent
// while streaming get no answer from it: their replies are part of the scripted stream.
class SplitPeer final : public Transport {
 public:
  SplitPeer(std::string stream, std::vector<std::size_t> reads) : stream_(std::move(stream)), reads_(std::move(reads)) {}
  ReadResult read(std::span<std::uint8_t> out, std::chrono::microseconds) noexcept override {
    std::size_t n = 0;
    if (!replies_.empty()) {
      n = std::min(out.size(), replies_.size());
      std::copy_n(replies_.begin(), n, out.begin());
      replies_.erase(0, n);
    } else if (streaming_ && at_ < stream_.size()) {
      n = std::min({out.size(), stream_.size() - at_, next_ < reads_.size() ? reads_[next_] : stream_.size()});
      ++next_;
      std::copy_n(stream_.begin() + static_cast<std::ptrdiff_t>(at_), n, out.begin());
      at_ += n;
    } else {
      return ReadResult{0, streaming_ ? ReadStatus::kEnd : ReadStatus::kTimeout, 0};
    }
    return ReadResult{n, ReadStatus::kData, ++time_};
  }
  void write(std::span<const std::uint8_t> bytes) override {
    sent_.append(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    for (std::size_t end; (end = sent_.find("\r\n")) != std::string::npos;) {
      const std::string line = sent_.substr(0, end);
      sent_.erase(0, end + 2);
      lines_.push_back(line);
      if (streaming_) continue;
      if (line == "id") replies_ += "ok magtrack-fw 0.1.0 sim k=1\r\n";
      else if (line == "map") replies_ += "ok map 0x01 k=1\r\n";
      else if (line == "temp") replies_ += "ok temp 21.0\r\n";
      else replies_ += "ok " + std::string(line == "binary" ? "binary" : line) + "\r\n";
      if (line == "start") streaming_ = true;
    }
  }
  std::string description() const override { return "split peer"; }
  TransportCounters counters() const override { return {}; }
  bool writable() const override { return true; }
  const std::vector<std::string>& lines() const { return lines_; }

 private:
  std::string stream_, sent_, replies_;
  std::vector<std::size_t> reads_;
  std::size_t at_ = 0, next_ = 0;
  bool streaming_ = false;
  std::vector<std::string> lines_;
  std::uint64_t time_ = 0;
};

struct StreamRun {
  std::vector<RawFrame> frames;
  DecoderCounters counters;
  DeviceStream::Readings readings;
  std::vector<std::string> lines;
};

StreamRun run_split(const std::string& stream, std::vector<std::size_t> reads, bool ask) {
  auto owned = std::make_unique<SplitPeer>(stream, std::move(reads));
  SplitPeer& peer = *owned;
  DeviceStream ds(std::move(owned));
  EXPECT_EQ(ds.start_temperature_c(), std::optional<double>(21.0));
  if (ask) {
    EXPECT_TRUE(ds.request_temperature());
    EXPECT_FALSE(ds.request_temperature());  // one outstanding at a time
  }
  StreamRun run;
  FrameDecoder decoder(DecoderOptions{1, 0, true});
  std::uint8_t buf[512];
  for (int guard = 0; guard < 100000; ++guard) {
    const ReadResult r = ds.read(buf, 1ms);
    decoder.feed(std::span<const std::uint8_t>(buf, r.bytes), [&](const RawFrame& f) { run.frames.push_back(f); },
                 [](const SequenceGap&) {}, r.receive_time_ns);
    if (r.status == ReadStatus::kEnd) break;
  }
  run.counters = decoder.counters();
  run.readings = ds.readings();
  run.lines = peer.lines();
  return run;
}

// The reply to a `temp` sent while frames stream is taken out of the stream wherever the reads cut it,
// and every frame, including one that begins with the bytes "err ", reaches the decoder unchanged.
TEST(DeviceStreamScripted, TemperatureReplyIsTakenOutOfTheStreamAtEverySplit) {
  const std::string look_alike = frame(4793, {-1776, 5, -5});  // starts with "err "
  ASSERT_EQ(look_alike.substr(0, 4), "err ");
  const std::string f1 = frame(1, {1, 2, 3}), f2 = frame(4794, {7, 8, 9}), f3 = frame(4795, {-1, -2, -3});
  const std::string stream = f1 + look_alike + "ok temp 23.5\r\n" + f2 + f3;
  std::vector<std::vector<std::size_t>> splits;
  for (std::size_t p = 1; p < stream.size(); ++p) splits.push_back({p});
  splits.push_back(std::vector<std::size_t>(stream.size(), 1));  // one byte per read
  for (const auto& reads : splits) {
    const StreamRun run = run_split(stream, reads, /*ask=*/true);
    const std::string where = "first read " + std::to_string(reads[0]) + " of " + std::to_string(reads.size());
    ASSERT_EQ(run.frames.size(), 4u) << where;
    EXPECT_EQ(run.frames[1].sequence - run.frames[0].sequence, 4792u) << where;
    EXPECT_EQ(run.frames[3].count(0, 2), -3) << where;
    EXPECT_EQ(run.counters.frames_rejected(), 0u) << where;
    EXPECT_EQ(run.counters.bytes_discarded, 0u) << where;
    EXPECT_EQ(run.counters.bytes_fed, f1.size() + look_alike.size() + f2.size() + f3.size()) << where;
    EXPECT_EQ(run.readings.requested, 1u) << where;
    EXPECT_EQ(run.readings.answered, 1u) << where;
    EXPECT_DOUBLE_EQ(run.readings.last_c, 23.5) << where;
  }
  const StreamRun run = run_split(stream, {}, true);
  EXPECT_EQ(run.lines, (std::vector<std::string>{"stop", "binary", "id", "map", "temp", "start", "temp"}));
}

// A refusal answers the request; a reply nobody asked for is taken out too (counted); a line that is no
// reply (an ASCII data line) and a piece cut off by the end of the stream are handed out as they are.
TEST(DeviceStreamScripted, RefusalsUnaskedRepliesAndOtherLines) {
  const std::string f1 = frame(1, {1, 2, 3}), f2 = frame(2, {4, 5, 6});
  StreamRun run = run_split(f1 + "err no temperature\r\n" + f2 + "ok stop\r\n" + "17 1 2 3\r\n" + f2 + "ok te", {}, true);
  EXPECT_EQ(run.readings.unavailable, 1u);
  EXPECT_EQ(run.readings.answered, 0u);
  EXPECT_EQ(run.readings.other_replies, 1u);
  ASSERT_EQ(run.frames.size(), 2u);  // the data line merges with the frame behind it: one rejected run
  EXPECT_EQ(run.counters.frames_rejected(), 1u);
  EXPECT_EQ(run.counters.bytes_fed, f1.size() + f2.size() + 10u + f2.size() + 5u);
  EXPECT_EQ(run.counters.bytes_accepted, f1.size() + f2.size());
}

// --- the real firmware console: magtrack-fw-sim through the sim: transport -------------------------

TEST(DeviceClientSim, TheFirmwareConsoleAnswersEveryCommand) {
  auto t = open_transport("sim:--sensors 0x3D");
  EXPECT_THAT(t->description(), HasSubstr("magtrack-fw-sim"));
  DeviceClient client(*t);
  Collected got;
  got.attach(client);
  const DeviceIdentity id = client.identify();
  EXPECT_EQ(id.firmware, "magtrack-fw");
  EXPECT_EQ(id.board, "sim");
  EXPECT_EQ(id.num_sensors, 5u);
  EXPECT_EQ(client.sensor_map().map, 0x3Du);
  EXPECT_EQ(client.scan().num_sensors, 5u);
  EXPECT_EQ(client.set_rate(50), 50u);
  EXPECT_EQ(client.set_range(200), 200u);
  EXPECT_EQ(client.set_filter(1), 1u);
  EXPECT_EQ(client.set_filter(0), 0u);
  EXPECT_EQ(client.set_oversampling(8), 8u);
  EXPECT_EQ(client.set_rate(100), 100u);
  EXPECT_EQ(client.status().rate, 100u);
  try {
    client.set_rate(500);
    ADD_FAILURE();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.reason(), "out of range");
  }
  // The simulated board has no thermometer or supply divider: clear refusals.
  EXPECT_THAT([&] { (void)client.temperature_c(); }, ::testing::ThrowsMessage<DeviceError>(HasSubstr("no temperature")));
  EXPECT_THAT([&] { (void)client.supply_volts(); }, ::testing::ThrowsMessage<DeviceError>(HasSubstr("no supply")));

  // One-shot read, binary then ASCII: 5 sensors, the rotating scene's ~(0, 20, -42) uT background.
  const OneShotReading bin = client.read_once();
  EXPECT_FALSE(bin.ascii);
  ASSERT_EQ(bin.counts.size(), 15u);
  EXPECT_EQ(bin.bytes.size(), wire::frame_size(5));
  EXPECT_LT(bin.counts[2], -400);  // z ~ -42 uT at 13.2 counts/uT
  client.set_ascii();
  const OneShotReading text = client.read_once();
  EXPECT_TRUE(text.ascii);
  ASSERT_EQ(text.counts.size(), 15u);
  EXPECT_LT(text.counts[2], -400);
  client.set_binary();

  // Streaming: frames go to the sink while commands are answered.
  client.start();
  std::this_thread::sleep_for(300ms);
  const DeviceStatus during = client.status();  // answered amid streaming frames
  EXPECT_GT(during.frames, 5u);
  client.stop();
  EXPECT_GE(got.frames.size(), 5u);
  EXPECT_EQ(got.decoder.counters().frames_rejected(), 0u);
  for (const RawFrame& f : got.frames) EXPECT_EQ(f.num_sensors, 5u);
}

TEST(DeviceClientSim, CalibrationRecordingAndImage) {
  auto t = open_transport("sim:--sensors 0x0F");
  DeviceClient client(*t);
  EXPECT_FALSE(client.calibration_status().has_value());  // a fresh simulated EEPROM
  EXPECT_EQ(client.set_rate(20), 20u);
  EXPECT_EQ(client.start_recording(), 2000u);
  std::this_thread::sleep_for(600ms);
  client.stop();
  const auto cal = client.calibration_status();
  ASSERT_TRUE(cal.has_value());
  EXPECT_GE(cal->count, 3u);
  EXPECT_EQ(cal->num_sensors, 4u);
  EXPECT_EQ(cal->map, 0x0Fu);
  EXPECT_EQ(cal->rate, 20u);
  EXPECT_FALSE(cal->temperature_c.has_value());  // no thermometer on the simulated board
  const std::vector<std::uint8_t> image = client.download_image();
  // The EEPROM image (docs/calibration-image.md): 16-byte header, then the records; its CRC checks out.
  ASSERT_GE(image.size(), 16u);
  EXPECT_EQ(std::string(image.begin(), image.begin() + 4), "MTCL");
  EXPECT_EQ(image.size(), 16u + std::size_t{cal->count} * cal->num_sensors * 6u);
  CalibrationImageInfo info;
  const CalibrationSet set = read_calibration_image(image, &info);
  EXPECT_EQ(info.sensor_map, 0x0Fu);
  EXPECT_EQ(info.rate_hz, 20u);
  EXPECT_EQ(info.image_bytes, image.size());
  EXPECT_EQ(set.num_sensors, 4u);
  EXPECT_EQ(set.counts.size(), std::size_t{cal->count} * 12u);
  client.stop();  // still talking after the raw bytes
}

}  // namespace
}  // namespace magtrack

namespace magtrack {
namespace {

// DeviceStream: the frames that follow `ok start` start at a frame boundary, so an aligned decoder
// accepts every one of them, including those the client had already read behind the reply.
TEST(DeviceStreamSim, StartsIdentifiesAndHandsOutEveryByteOfTheStream) {
  DeviceStream stream(open_transport("sim:--sensors 0x03"));
  EXPECT_THAT(stream.identity(), HasSubstr("magtrack-fw 0.1.0 sim k=2"));
  EXPECT_EQ(stream.sensor_map().map, 0x03u);
  FrameDecoder decoder(DecoderOptions{2, 0, true});
  std::size_t frames = 0;
  std::uint8_t buf[256];
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (frames < 20 && std::chrono::steady_clock::now() < deadline) {
    const ReadResult r = stream.read(buf, 100ms);
    ASSERT_TRUE(r.status == ReadStatus::kData || r.status == ReadStatus::kTimeout);
    decoder.feed(std::span<const std::uint8_t>(buf, r.bytes), [&](const RawFrame&) { ++frames; },
                 [](const SequenceGap&) {}, r.receive_time_ns);
  }
  EXPECT_EQ(frames, 20u);
  EXPECT_EQ(decoder.counters().frames_rejected(), 0u);
  EXPECT_EQ(decoder.counters().bytes_discarded, 0u);
}

// The real console: the temperature asked before `start` and again while frames stream, every frame kept.
TEST(DeviceStreamSim, TemperatureWhileStreamingCostsNoFrame) {
  DeviceStream stream(open_transport("sim:--sensors 0x03 --temperature 21.5"));
  ASSERT_TRUE(stream.start_temperature_c().has_value());
  EXPECT_DOUBLE_EQ(*stream.start_temperature_c(), 21.5);
  FrameDecoder decoder(DecoderOptions{2, 0, true});
  std::size_t frames = 0;
  std::uint8_t buf[4096];
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while ((frames < 60 || stream.readings().answered < 3) && std::chrono::steady_clock::now() < deadline) {
    if (frames % 10 == 0) (void)stream.request_temperature();
    const ReadResult r = stream.read(buf, 100ms);
    ASSERT_TRUE(r.status == ReadStatus::kData || r.status == ReadStatus::kTimeout);
    decoder.feed(std::span<const std::uint8_t>(buf, r.bytes), [&](const RawFrame&) { ++frames; },
                 [](const SequenceGap&) {}, r.receive_time_ns);
  }
  EXPECT_GE(stream.readings().answered, 3u);
  EXPECT_DOUBLE_EQ(stream.readings().last_c, 21.5);
  EXPECT_EQ(stream.readings().other_replies, 0u);
  EXPECT_EQ(decoder.counters().frames_rejected(), 0u);
  EXPECT_EQ(decoder.counters().bytes_discarded, 0u);
  EXPECT_EQ(decoder.counters().frames_missing, 0u);
}

TEST(DeviceStreamSim, ABoardWithoutThermometerSaysSo) {
  DeviceStream stream(open_transport("sim:--sensors 0x01"));
  EXPECT_FALSE(stream.start_temperature_c().has_value());
  EXPECT_TRUE(stream.request_temperature());
  std::uint8_t buf[4096];
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (stream.readings().unavailable == 0 && std::chrono::steady_clock::now() < deadline) (void)stream.read(buf, 100ms);
  EXPECT_EQ(stream.readings().unavailable, 1u);
  EXPECT_EQ(stream.readings().answered, 0u);
}

TEST(DeviceStreamSim, SomethingElseOnTheOtherEndIsRefused) {
  EXPECT_THAT([] { DeviceStream s(open_process({"/bin/sh", "-c", "while read l; do printf 'ok whatever\\r\\n'; done"})); },
              ::testing::ThrowsMessage<Error>(HasSubstr("unexpected reply")));
}

}  // namespace
}  // namespace magtrack
