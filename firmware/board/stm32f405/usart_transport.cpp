#include "board/stm32f405/usart_transport.hpp"

#include "board/stm32f405/registers.hpp"

namespace magtrack::fw::stm32 {

UsartTransport::UsartTransport(std::uint32_t apb2_hz, std::uint32_t baud) {
  reg<rcc::kApb2enr>() |= (1u << 4);  // USART1EN
  const std::uint32_t readback = reg<rcc::kApb2enr>();
  (void)readback;
  reg<usart1::kBrr>() = (apb2_hz + baud / 2) / baud;  // 16x oversampling: mantissa.fraction in one
  reg<usart1::kCr1>() = (1u << 13) | (1u << 3) | (1u << 2);  // UE, TE, RE
}

void UsartTransport::poll() {
  for (int budget = 64; budget > 0; --budget) {
    const std::uint32_t sr = reg<usart1::kSr>();
    bool moved = false;
    if ((sr & (1u << 5)) != 0) {  // RXNE
      const auto byte = static_cast<std::uint8_t>(reg<usart1::kDr>() & 0xFFu);
      rx_.push(&byte, 1);
      moved = true;
    }
    if ((sr & (1u << 7)) != 0 && !tx_.empty()) {  // TXE
      std::uint8_t byte = 0;
      tx_.pop(&byte, 1);
      reg<usart1::kDr>() = byte;
      moved = true;
    }
    if (!moved) return;
  }
}

}  // namespace magtrack::fw::stm32
