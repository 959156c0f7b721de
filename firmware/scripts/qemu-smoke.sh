#!/bin/sh
# Boots magtrack-fw.elf on QEMU's netduinoplus2 (an STM32F405), types commands on USART1 and checks
# the replies: proves the vector table, reset handler, clock fallback, SysTick-driven scheduler,
# console task and parser, the USART1 receive interrupt, the fault path and the bootloader entry on
# the real image. Every wait is for an event (a reply line, the next boot's banner): the steps are in
# qemu_image_test.py, mode `smoke`.
#   usage: qemu-smoke.sh <magtrack-fw.elf> [qemu-system-arm]
set -eu
exec python3 "$(dirname "$0")/qemu_image_test.py" smoke "$@"
