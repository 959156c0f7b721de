#include "board/stm32f405/usart_transport.hpp"

#include "board/stm32f405/registers.hpp"

namespace {
magtrack::fw::stm32::UsartTransport* g_usart1 = nullptr;
}  // namespace

extern "C" void USART1_IRQHandler() {
  if (g_usart1 != nullptr) g_usart1->on_interrupt();
}

namespace magtrack::fw::stm32 {

UsartTransport::UsartTransport(std::uint32_t apb2_hz, std::uint32_t baud) : baud_(baud) {
  reg<rcc::kApb2enr>() |= (1u << 4);  // USART1EN
  const std::uint32_t readback = reg<rcc::kApb2enr>();
  (void)readback;
  reg<usart1::kBrr>() = (apb2_hz + baud / 2) / baud;  // 16x oversampling: mantissa.fraction in one
  g_usart1 = this;
  reg<usart1::kCr1>() = usart1::kCr1Ue | usart1::kCr1Te | usart1::kCr1Re | usart1::kCr1Rxneie;
  reg<nvic::iser(nvic::kUsart1Irq)>() = nvic::iser_bit(nvic::kUsart1Irq);
}

// RXNE (or ORE, which also raises the interrupt with RXNEIE): reading SR then DR clears both.
void UsartTransport::on_interrupt() {
  const std::uint32_t sr = reg<usart1::kSr>();
  if ((sr & (usart1::kSrRxne | usart1::kSrOre)) == 0) return;
  const auto byte = static_cast<std::uint8_t>(reg<usart1::kDr>() & 0xFFu);
  if ((sr & usart1::kSrOre) != 0) rx_overruns_ = rx_overruns_ + 1;
  if (rx_.push(&byte, 1) == 0) rx_dropped_ = rx_dropped_ + 1;
}

void UsartTransport::poll() {
  for (int budget = 64; budget > 0 && !tx_.empty(); --budget) {
    if ((reg<usart1::kSr>() & usart1::kSrTxe) == 0) return;
    std::uint8_t byte = 0;
    tx_.pop(&byte, 1);
    reg<usart1::kDr>() = byte;
  }
}

}  // namespace magtrack::fw::stm32
