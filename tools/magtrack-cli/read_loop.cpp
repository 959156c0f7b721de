#include "read_loop.hpp"

#include <stdexcept>
#include <string>

namespace magtrack::cli {

bool ReadLoopOptions::IsValid(std::string* why) const {
  auto bad = [&](const char* text) {
    if (why != nullptr) *why = text;
    return false;
  };
  if (buffer_bytes < 64 || buffer_bytes > (std::size_t{64} << 20)) return bad("read buffer must be 64 B .. 64 MiB");
  if (!busy_poll && wait.count() <= 0) return bad("a blocking read loop needs a positive wait");
  return true;
}

ReadLoop::ReadLoop(Transport& transport, FrameDecoder& decoder, const ReadLoopOptions& options)
    : transport_(transport), decoder_(decoder), options_(options) {
  std::string why;
  if (!options_.IsValid(&why)) throw std::invalid_argument("ReadLoop: " + why);
  buffer_.resize(options_.buffer_bytes);
}

void ReadLoop::spin_pause() noexcept {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#elif defined(__aarch64__)
  asm volatile("yield");
#endif
}

}  // namespace magtrack::cli
