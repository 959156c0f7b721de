/* STM32F405RG: 1 MB flash at 0x0800 0000, 112 KB + 16 KB contiguous SRAM at 0x2000 0000
   (SRAM1 + SRAM2 = 128 KB; the 64 KB CCM at 0x1000 0000 is not used). */
ENTRY(Reset_Handler)

MEMORY
{
  FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

_stack_size = 8K;
_estack = ORIGIN(RAM) + LENGTH(RAM);
_stack_limit = _estack - _stack_size;  /* the scheduler's stack canary lives here */

SECTIONS
{
  .isr_vector : ALIGN(4)
  {
    KEEP(*(.isr_vector))
  } > FLASH

  .text : ALIGN(4)
  {
    *(.text .text.*)
    *(.rodata .rodata.*)
    KEEP(*(.init))
    KEEP(*(.fini))
    . = ALIGN(4);
  } > FLASH

  .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

  .init_array : ALIGN(4)
  {
    __init_array_start = .;
    KEEP(*(SORT(.init_array.*)))
    KEEP(*(.init_array))
    __init_array_end = .;
  } > FLASH

  _sidata = LOADADDR(.data);
  .data : ALIGN(4)
  {
    _sdata = .;
    *(.data .data.*)
    . = ALIGN(4);
    _edata = .;
  } > RAM AT > FLASH

  .bss (NOLOAD) : ALIGN(4)
  {
    _sbss = .;
    *(.bss .bss.*)
    *(COMMON)
    . = ALIGN(4);
    _ebss = .;
  } > RAM

  /* Not zeroed at boot: survives a reset (a copy of the fault record, see faults.cpp). */
  .noinit (NOLOAD) : ALIGN(4)
  {
    *(.noinit .noinit.*)
    . = ALIGN(4);
  } > RAM

  /* The stack is reserved so the size report (and the linker) catches RAM overflow. */
  .stack (NOLOAD) : ALIGN(8)
  {
    . = . + _stack_size;
  } > RAM
  ASSERT(ADDR(.stack) + _stack_size <= _estack, "RAM overflow: .data + .bss + .noinit + stack exceed 128 KB")

  /DISCARD/ : { *(.ARM.attributes) }
}
