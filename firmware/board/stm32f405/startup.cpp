// Vector table and reset handler: copy .data, zero .bss, enable the FPU, run static constructors,
// call magtrack_main(). The SysTick handler lives in systick_clock.cpp.
#include <cstdint>

#include "board/stm32f405/bootloader.hpp"
#include "board/stm32f405/registers.hpp"

extern "C" {
extern std::uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;  // from the linker script
using InitFn = void (*)();
extern InitFn __init_array_start[], __init_array_end[];

[[noreturn]] void magtrack_main();  // board/stm32f405/main.cpp
[[noreturn]] void Reset_Handler();
[[noreturn]] void Default_Handler();
void HardFault_Handler();   // board/stm32f405/faults.cpp: record, release the battery, reset
void MemManage_Handler();
void BusFault_Handler();
void UsageFault_Handler();
void SysTick_Handler();
void USART1_IRQHandler();  // board/stm32f405/usart_transport.cpp
}

extern "C" [[noreturn]] void Default_Handler() {
  for (;;) {
  }
}

extern "C" [[noreturn]] void Reset_Handler() {
  // A `dfu` request from before the reset: the ROM bootloader wants the MCU as the reset left it.
  magtrack::fw::stm32::jump_to_bootloader_if_requested();
  // FPU first: the compiler may use FP registers in the copy loops or constructors.
  magtrack::fw::stm32::reg<magtrack::fw::stm32::scb::kCpacr>() |= (0xFu << 20);
  __asm volatile("dsb\n isb" ::: "memory");

  const std::uint32_t* src = &_sidata;
  for (std::uint32_t* dst = &_sdata; dst < &_edata;) *dst++ = *src++;
  for (std::uint32_t* dst = &_sbss; dst < &_ebss;) *dst++ = 0;

  for (InitFn* f = __init_array_start; f < __init_array_end; ++f) (*f)();

  magtrack_main();
}

namespace {
using Vector = void (*)();
constexpr std::uint32_t kVectors = 16 + 82;  // core exceptions + STM32F405 IRQs
}  // namespace
static_assert(magtrack::fw::stm32::nvic::kUsart1Irq == 37, "USART1_IRQHandler's place in g_vectors below");

// Core exceptions; peripheral IRQs go to Default_Handler except USART1 (receive interrupt).
extern "C" __attribute__((section(".isr_vector"), used)) const Vector g_vectors[kVectors] = {
    reinterpret_cast<Vector>(&_estack),  // initial stack pointer
    Reset_Handler,
    Default_Handler,    // NMI
    HardFault_Handler,  // HardFault
    MemManage_Handler,
    BusFault_Handler,
    UsageFault_Handler,
    nullptr, nullptr, nullptr, nullptr,
    Default_Handler,  // SVCall
    Default_Handler,  // DebugMonitor
    nullptr,
    Default_Handler,  // PendSV
    SysTick_Handler,
#define MAGTRACK_D1 Default_Handler,
#define MAGTRACK_D4 MAGTRACK_D1 MAGTRACK_D1 MAGTRACK_D1 MAGTRACK_D1
#define MAGTRACK_D20 MAGTRACK_D4 MAGTRACK_D4 MAGTRACK_D4 MAGTRACK_D4 MAGTRACK_D4
    MAGTRACK_D20 MAGTRACK_D4 MAGTRACK_D4 MAGTRACK_D4 MAGTRACK_D4 MAGTRACK_D1  // IRQ 0..36
    USART1_IRQHandler,                                                        // IRQ 37
    MAGTRACK_D20 MAGTRACK_D20 MAGTRACK_D4                                     // IRQ 38..81
#undef MAGTRACK_D20
#undef MAGTRACK_D4
#undef MAGTRACK_D1
};
