// The few STM32F405 peripheral registers the firmware uses, with addresses from the reference manual
// (RM0090: memory map Table 1, RCC section 7.3, GPIO 8.4, USART 30.6, FLASH 3.9) and the Cortex-M4
// system control space (ARM DDI 0403 / PM0214). No vendor headers.
#pragma once

#include <cstdint>

namespace magtrack::fw::stm32 {

using Reg = volatile std::uint32_t;

template <std::uintptr_t Addr>
inline Reg& reg() {
  return *reinterpret_cast<Reg*>(Addr);  // NOLINT: memory-mapped register
}

// ---- Cortex-M4 system control space
namespace scb {
inline constexpr std::uintptr_t kIcsr = 0xE000ED04;  // PENDSTSET bit26: SysTick exception pending
inline constexpr std::uint32_t kIcsrPendstset = 1u << 26;
inline constexpr std::uintptr_t kVtor = 0xE000ED08;
inline constexpr std::uintptr_t kAircr = 0xE000ED0C;  // VECTKEY 0x05FA << 16, SYSRESETREQ bit2
inline constexpr std::uintptr_t kShcsr = 0xE000ED24;  // MEMFAULTENA 16, BUSFAULTENA 17, USGFAULTENA 18
inline constexpr std::uintptr_t kCfsr = 0xE000ED28;   // MMFSR | BFSR << 8 | UFSR << 16
inline constexpr std::uintptr_t kHfsr = 0xE000ED2C;
inline constexpr std::uintptr_t kMmfar = 0xE000ED34;
inline constexpr std::uintptr_t kBfar = 0xE000ED38;
inline constexpr std::uintptr_t kCpacr = 0xE000ED88;  // FPU access: CP10/CP11 full access = 0xF << 20
inline constexpr std::uint32_t kAircrReset = (0x05FAu << 16) | (1u << 2);
inline constexpr std::uint32_t kShcsrFaultsEnabled = (1u << 16) | (1u << 17) | (1u << 18);
}  // namespace scb
namespace scb_debug {
inline constexpr std::uintptr_t kDemcr = 0xE000EDFC;  // TRCENA bit24: powers the DWT and ITM
inline constexpr std::uint32_t kDemcrTrcena = 1u << 24;
}  // namespace scb_debug
namespace dwt {  // data watchpoint and trace unit (ARMv7-M ARM C1.8)
inline constexpr std::uintptr_t kCtrl = 0xE0001000;    // CYCCNTENA bit0
inline constexpr std::uintptr_t kCyccnt = 0xE0001004;  // free-running core cycle counter
inline constexpr std::uintptr_t kLar = 0xE0001FB0;     // lock access: 0xC5ACCE55 unlocks (where implemented)
inline constexpr std::uint32_t kCtrlCyccntena = 1u << 0;
inline constexpr std::uint32_t kLarKey = 0xC5ACCE55;
}  // namespace dwt
namespace nvic {
inline constexpr std::uintptr_t kIser0 = 0xE000E100;  // set-enable, one bit per IRQ, 32 per register
inline constexpr std::uintptr_t iser(unsigned irq) { return kIser0 + 4 * (irq / 32); }
inline constexpr std::uint32_t iser_bit(unsigned irq) { return 1u << (irq % 32); }
inline constexpr unsigned kUsart1Irq = 37;  // RM0090 Table 61 (vector table position 37)
}  // namespace nvic
namespace systick {
inline constexpr std::uintptr_t kCtrl = 0xE000E010;  // ENABLE bit0, TICKINT bit1, CLKSOURCE bit2
inline constexpr std::uintptr_t kLoad = 0xE000E014;
inline constexpr std::uintptr_t kVal = 0xE000E018;
}  // namespace systick

// ---- FLASH interface (0x4002 3C00), RM0090 3.9
namespace flash {
inline constexpr std::uintptr_t kAcr = 0x40023C00;  // LATENCY[2:0], PRFTEN bit8, ICEN bit9, DCEN bit10
inline constexpr std::uintptr_t kOptkeyr = 0x40023C08;
inline constexpr std::uintptr_t kSr = 0x40023C0C;     // BSY bit16
inline constexpr std::uintptr_t kOptcr = 0x40023C14;  // OPTLOCK bit0, OPTSTRT bit1, BOR_LEV[3:2]
inline constexpr std::uint32_t kOptKey1 = 0x08192A3B;
inline constexpr std::uint32_t kOptKey2 = 0x4C5D6E7F;
inline constexpr std::uint32_t kSrBsy = 1u << 16;
inline constexpr std::uint32_t kOptcrLock = 1u << 0;
inline constexpr std::uint32_t kOptcrStart = 1u << 1;
inline constexpr std::uint32_t kOptcrBorMask = 0x3u << 2;  // 00 = level 3 (2.70 V) ... 11 = off (default)
}

// ---- PWR (0x4000 7000) and backup SRAM (0x4002 4000, 4 KB)
namespace pwr {
inline constexpr std::uintptr_t kCr = 0x40007000;  // DBP bit8: write access to the backup domain
inline constexpr std::uint32_t kCrDbp = 1u << 8;
}  // namespace pwr
inline constexpr std::uintptr_t kBackupSram = 0x40024000;

// ---- IWDG (0x4000 3000), RM0090 19.4; clocked by the LSI (~32 kHz, 17..47 kHz)
namespace iwdg {
inline constexpr std::uintptr_t kKr = 0x40003000;   // 0xCCCC start, 0x5555 unlock PR/RLR, 0xAAAA reload
inline constexpr std::uintptr_t kPr = 0x40003004;   // prescaler: 4 << PR
inline constexpr std::uintptr_t kRlr = 0x40003008;  // reload, 12 bits
inline constexpr std::uintptr_t kSr = 0x4000300C;   // PVU bit0, RVU bit1: update in progress
}  // namespace iwdg

// ---- RCC (0x4002 3800)
namespace rcc {
inline constexpr std::uintptr_t kBase = 0x40023800;
inline constexpr std::uintptr_t kCr = kBase + 0x00;       // HSION 0, HSIRDY 1, HSEON 16, HSERDY 17, PLLON 24, PLLRDY 25
inline constexpr std::uintptr_t kPllcfgr = kBase + 0x04;  // PLLM[5:0], PLLN[14:6], PLLP[17:16], PLLSRC 22, PLLQ[27:24]
inline constexpr std::uintptr_t kCfgr = kBase + 0x08;     // SW[1:0], SWS[3:2], HPRE[7:4], PPRE1[12:10], PPRE2[15:13]
inline constexpr std::uintptr_t kAhb1enr = kBase + 0x30;  // GPIOAEN 0, GPIOBEN 1, GPIOCEN 2, BKPSRAMEN 18
inline constexpr std::uintptr_t kAhb2enr = kBase + 0x34;  // OTGFSEN 7
inline constexpr std::uintptr_t kApb1enr = kBase + 0x40;  // PWREN 28
inline constexpr std::uintptr_t kApb2enr = kBase + 0x44;  // USART1EN 4
inline constexpr std::uintptr_t kCsr = kBase + 0x74;      // reset flags [31:25], RMVF bit24 clears them
inline constexpr std::uint32_t kCsrRmvf = 1u << 24;
inline constexpr std::uint32_t kAhb1BkpsramEn = 1u << 18;
inline constexpr std::uint32_t kApb1PwrEn = 1u << 28;
}  // namespace rcc

// ---- GPIO ports (0x4002 0000 + 0x400 * n)
namespace gpio {
inline constexpr std::uintptr_t kPortA = 0x40020000;
inline constexpr std::uintptr_t kPortB = 0x40020400;
inline constexpr std::uintptr_t kPortC = 0x40020800;
inline constexpr std::uintptr_t kModer = 0x00;    // 2 bits per pin: 00 input, 01 output, 10 AF, 11 analog
inline constexpr std::uintptr_t kOtyper = 0x04;   // 1 = open drain
inline constexpr std::uintptr_t kOspeedr = 0x08;  // 2 bits per pin
inline constexpr std::uintptr_t kPupdr = 0x0C;    // 2 bits per pin: 01 pull-up, 10 pull-down
inline constexpr std::uintptr_t kIdr = 0x10;
inline constexpr std::uintptr_t kOdr = 0x14;
inline constexpr std::uintptr_t kBsrr = 0x18;     // low half: set, high half: reset
inline constexpr std::uintptr_t kAfrl = 0x20;
inline constexpr std::uintptr_t kAfrh = 0x24;

inline Reg& at(std::uintptr_t port, std::uintptr_t offset) { return *reinterpret_cast<Reg*>(port + offset); }
}  // namespace gpio

// ---- USART1 (0x4001 1000, APB2)
namespace usart1 {
inline constexpr std::uintptr_t kBase = 0x40011000;
inline constexpr std::uintptr_t kSr = kBase + 0x00;   // ORE bit3, RXNE bit5, TXE bit7
inline constexpr std::uintptr_t kDr = kBase + 0x04;
inline constexpr std::uintptr_t kBrr = kBase + 0x08;
inline constexpr std::uintptr_t kCr1 = kBase + 0x0C;  // RE bit2, TE bit3, RXNEIE bit5, UE bit13
inline constexpr std::uint32_t kSrOre = 1u << 3;
inline constexpr std::uint32_t kSrRxne = 1u << 5;
inline constexpr std::uint32_t kSrTxe = 1u << 7;
inline constexpr std::uint32_t kCr1Re = 1u << 2;
inline constexpr std::uint32_t kCr1Te = 1u << 3;
inline constexpr std::uint32_t kCr1Rxneie = 1u << 5;
inline constexpr std::uint32_t kCr1Ue = 1u << 13;
}  // namespace usart1

// ---- TIM2 (0x4000 0000, APB1): a 32-bit general-purpose timer (RM0090 18.4)
namespace tim2 {
inline constexpr std::uintptr_t kBase = 0x40000000;
inline constexpr std::uintptr_t kCr1 = kBase + 0x00;  // CEN bit0
inline constexpr std::uintptr_t kEgr = kBase + 0x14;  // UG bit0: reload the prescaler now
inline constexpr std::uintptr_t kCnt = kBase + 0x24;
inline constexpr std::uintptr_t kPsc = kBase + 0x28;  // counter clock = input / (PSC + 1)
inline constexpr std::uintptr_t kArr = kBase + 0x2C;
inline constexpr std::uint32_t kCr1Cen = 1u << 0;
inline constexpr std::uint32_t kEgrUg = 1u << 0;
inline constexpr std::uint32_t kRccApb1enrTim2en = 1u << 0;
}  // namespace tim2

// ---- ADC1 (0x4001 2000, APB2) and the common registers (0x4001 2300)
namespace adc1 {
inline constexpr std::uintptr_t kBase = 0x40012000;
inline constexpr std::uintptr_t kSr = kBase + 0x00;     // EOC bit1
inline constexpr std::uintptr_t kCr2 = kBase + 0x08;    // ADON bit0, SWSTART bit30
inline constexpr std::uintptr_t kSmpr1 = kBase + 0x0C;  // SMP16[20:18]
inline constexpr std::uintptr_t kSqr1 = kBase + 0x2C;   // L[23:20] = conversions - 1
inline constexpr std::uintptr_t kSqr3 = kBase + 0x34;   // SQ1[4:0]
inline constexpr std::uintptr_t kDr = kBase + 0x4C;
inline constexpr std::uintptr_t kCcr = 0x40012300 + 0x04;  // ADCPRE[17:16], TSVREFE bit23
}  // namespace adc1

// ---- USB OTG FS core (0x5000 0000), RM0090 section 34.16
namespace otg {
inline constexpr std::uintptr_t kBase = 0x50000000;
inline constexpr std::uintptr_t kGahbcfg = kBase + 0x008;
inline constexpr std::uintptr_t kGusbcfg = kBase + 0x00C;   // PHYSEL 6, TRDT[13:10], FDMOD 30
inline constexpr std::uintptr_t kGrstctl = kBase + 0x010;   // CSRST 0, RXFFLSH 4, TXFFLSH 5, TXFNUM[10:6], AHBIDL 31
inline constexpr std::uintptr_t kGintsts = kBase + 0x014;   // RXFLVL 4, USBSUSP 11, USBRST 12, ENUMDNE 13, IEPINT 18, OEPINT 19
inline constexpr std::uintptr_t kGintmsk = kBase + 0x018;
inline constexpr std::uintptr_t kGrxstsp = kBase + 0x020;   // EPNUM[3:0], BCNT[14:4], PKTSTS[20:17]
inline constexpr std::uintptr_t kGrxfsiz = kBase + 0x024;
inline constexpr std::uintptr_t kDieptxf0 = kBase + 0x028;  // start[15:0], depth[31:16] in words
inline constexpr std::uintptr_t kGccfg = kBase + 0x038;     // PWRDWN 16, NOVBUSSENS 21
inline constexpr std::uintptr_t kDieptxf1 = kBase + 0x104;  // + 4 (n - 1)
inline constexpr std::uintptr_t kDcfg = kBase + 0x800;      // DSPD[1:0], DAD[10:4]
inline constexpr std::uintptr_t kDctl = kBase + 0x804;      // SDIS 1, CGINAK 8
inline constexpr std::uintptr_t kDiepmsk = kBase + 0x810;
inline constexpr std::uintptr_t kDoepmsk = kBase + 0x814;
inline constexpr std::uintptr_t kDaint = kBase + 0x818;     // IN [15:0], OUT [31:16]
inline constexpr std::uintptr_t kDaintmsk = kBase + 0x81C;
inline constexpr std::uintptr_t kPcgcctl = kBase + 0xE00;
// Endpoint n: IN registers at 0x900 + 0x20 n, OUT registers at 0xB00 + 0x20 n.
inline constexpr std::uintptr_t diepctl(unsigned n) { return kBase + 0x900 + 0x20 * n; }  // MPSIZ, USBAEP 15, EPTYP[19:18], STALL 21, TXFNUM[25:22], CNAK 26, SNAK 27, SD0PID 28, EPDIS 30, EPENA 31
inline constexpr std::uintptr_t diepint(unsigned n) { return kBase + 0x908 + 0x20 * n; }  // XFRC 0
inline constexpr std::uintptr_t dieptsiz(unsigned n) { return kBase + 0x910 + 0x20 * n; } // XFRSIZ, PKTCNT from bit 19
inline constexpr std::uintptr_t doepctl(unsigned n) { return kBase + 0xB00 + 0x20 * n; }
inline constexpr std::uintptr_t doepint(unsigned n) { return kBase + 0xB08 + 0x20 * n; }  // XFRC 0, STUP 3
inline constexpr std::uintptr_t doeptsiz(unsigned n) { return kBase + 0xB10 + 0x20 * n; } // XFRSIZ, PKTCNT 19, STUPCNT[30:29]
inline constexpr std::uintptr_t fifo(unsigned n) { return kBase + 0x1000 + 0x1000 * n; }  // push IN n / pop RX
}  // namespace otg

inline constexpr std::uintptr_t kUniqueId = 0x1FFF7A10;  // 96-bit device ID

}  // namespace magtrack::fw::stm32
