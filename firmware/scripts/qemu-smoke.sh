#!/bin/sh
# Boots magtrack-fw.elf on QEMU's netduinoplus2 (an STM32F405), types commands on USART1 and checks
# the replies: proves the vector table, reset handler, clock fallback, SysTick-driven scheduler,
# console task and parser on the real image. QEMU 7.2 does not emulate the F4 GPIO ports, so no
# sensors answer there (the firmware must say so rather than hang).
#   usage: qemu-smoke.sh <magtrack-fw.elf> [qemu-system-arm]
set -eu
elf=$1
qemu=${2:-qemu-system-arm}
out=$(mktemp)
trap 'rm -f "$out"' EXIT
# Then 200 `status` in bursts of 10 (80 bytes back to back, faster than the console task reads them):
# received by the USART1 interrupt into the ring, every one must be answered.
(sleep 1; printf 'id\r\nmap\r\nrate 0\r\nrate 150\r\nstart\r\nstatus\r\n'; sleep 0.5
 i=0; while [ $i -lt 20 ]; do printf 'status\r\nstatus\r\nstatus\r\nstatus\r\nstatus\r\nstatus\r\nstatus\r\nstatus\r\nstatus\r\nstatus\r\n'; sleep 0.1; i=$((i + 1)); done
 # The fault path: `fault` executes an undefined instruction; the handler records it and resets; the
 # next boot's `status` names it (QEMU has no backup SRAM: the record's copy in .noinit RAM carries it).
 sleep 1; printf 'fault\r\n'; sleep 1.5; printf 'status\r\n'; sleep 1
 # `dfu`: the request survives the reset and the reset handler jumps into system memory; QEMU has
 # none there, so the read of 0x1FFF0000 bus-faults, and the next boot's `status` says so.
 printf 'dfu\r\n'; sleep 2; printf 'status\r\n'; sleep 1) |
  timeout 18 "$qemu" -M netduinoplus2 -nographic -monitor none -serial stdio -kernel "$elf" >"$out" 2>&1 || true
status=0
for expected in 'magtrack-fw [0-9.]* ready' 'ok magtrack-fw [0-9.]* stm32f405 k=0' 'ok map 0x00 k=0' \
                'err out of range' 'ok rate 150' 'err no sensors' 'ok status frames=0 .* rate=150 .* fault=none' \
                'ok fault: the board faults on purpose and resets' \
                'ok status .* fault=usagefault fault_pc=0x08[0-9a-f]* .*fault_cfsr=0x00010000' \
                'ok dfu: restarting into the ROM bootloader' 'ok status .* fault=hardfault .*fault_bfar=0x1fff0000'; do
  if ! grep -q "$expected" "$out"; then
    echo "missing: $expected"
    status=1
  fi
done
answered=$(grep -c 'ok status frames=0 .* fault=none' "$out" || true)
if [ "$answered" -ne 201 ]; then
  echo "status answered $answered times before the fault, expected 201"
  status=1
fi
if [ $status -ne 0 ]; then
  echo "---- QEMU output:"
  cat "$out"
fi
exit $status
