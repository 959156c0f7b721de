#include "board/stm32f405/bootloader.hpp"

#include <cstdint>

#include "board/stm32f405/registers.hpp"

namespace magtrack::fw::stm32 {
namespace {
constexpr std::uint32_t kRequest = 0xDF0B007Au;  // an unlikely value for RAM after power-up
constexpr std::uintptr_t kSystemMemory = 0x1FFF0000;  // RM0090 memory map: system memory, 30 KB
constexpr std::uintptr_t kSyscfgMemrmp = 0x40013800;  // SYSCFG_MEMRMP: MEM_MODE[1:0], 01 = system flash at 0
constexpr std::uint32_t kRccApb2enrSyscfgen = 1u << 14;

// Not zeroed at boot (.noinit), so it survives the system reset.
__attribute__((section(".noinit"))) volatile std::uint32_t g_request;
}  // namespace

void enter_system_bootloader() {
  g_request = kRequest;
  __asm volatile("dsb" ::: "memory");
  reg<scb::kAircr>() = scb::kAircrReset;
  __asm volatile("dsb" ::: "memory");
  for (;;) {
  }
}

void jump_to_bootloader_if_requested() {
  if (g_request != kRequest) return;
  g_request = 0;
  // System memory at address 0, as when BOOT0 selects it, then the bootloader's own stack and reset
  // vector from the head of system memory.
  reg<rcc::kApb2enr>() |= kRccApb2enrSyscfgen;
  *reinterpret_cast<volatile std::uint32_t*>(kSyscfgMemrmp) = 0x1u;
  __asm volatile("dsb\n isb" ::: "memory");
  const std::uint32_t sp = *reinterpret_cast<const volatile std::uint32_t*>(kSystemMemory);
  const std::uint32_t pc = *reinterpret_cast<const volatile std::uint32_t*>(kSystemMemory + 4);
  __asm volatile("msr msp, %0\n bx %1" : : "r"(sp), "r"(pc) : "memory");
  for (;;) {
  }
}

}  // namespace magtrack::fw::stm32
