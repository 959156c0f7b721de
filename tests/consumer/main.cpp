// Uses the installed headers and library: prints the linked version and encodes/parses one frame.
#include <magtrack/version.hpp>
#include <magtrack/wire.hpp>

#include <cstdint>
#include <cstdio>
#include <cstring>

int main() {
  const std::int16_t xyz[3] = {-8192, 0, 8191};
  std::uint8_t frame[magtrack::wire::frame_size(1)];
  const std::size_t n = magtrack::wire::encode_frame(42, xyz, 1, frame, sizeof frame);
  unsigned seq = 0;
  std::size_t k = 0;
  std::int16_t back[3] = {};
  const auto status = magtrack::wire::parse_frame_body(frame, n - 1, 1, seq, back, k);
  if (status != magtrack::wire::FrameStatus::kOk || seq != 42 || std::memcmp(xyz, back, sizeof xyz) != 0) {
    std::puts("consumer: round trip failed");
    return 1;
  }
  if (std::strcmp(magtrack::library_version(), MAGTRACK_VERSION_STRING) != 0) {
    std::puts("consumer: header and library versions differ");
    return 1;
  }
  std::printf("consumer: magtrack %s ok\n", magtrack::library_version());
  return 0;
}
