#!/usr/bin/env bash
# Installs every Debian 12 package magtrack needs to build, test and cross-build its firmware.
# Idempotent: installs only what is missing, and prints what it installs. Needs root (or sudo).
set -euo pipefail

# libudev-dev: libusb-1.0's private dependency, for `pkg-config --static magtrack` (tests/consumer).
# python3-dev, python3-numpy, python3-pytest, pybind11-dev: the Python module and its tests (python/).
# umockdev, libumockdev-dev: the emulated USB bus of magtrack-usb-sim, where the libusb transport is tested.
# libcpp-httplib-dev: magtrack-cli's live view (view, track --serve); chromium, chromium-driver and
# python3-selenium: the live view's test in a real browser (tests/browser).
# mold: the linker (cmake/MagtrackCompiler.cmake: large static executables link in a fraction of GNU ld's time).
# bsdutils: script(1), the pty of the progress-line test (tests/integration/device_faults_test.cpp;
# essential in Debian, listed so that the need is written down).
packages=(
  build-essential cmake ninja-build mold pkg-config git python3 python3-venv bsdutils
  libeigen3-dev libceres-dev libusb-1.0-0-dev libudev-dev libfmt-dev
  libgtest-dev libgmock-dev libbenchmark-dev libcli11-dev nlohmann-json3-dev
  gcc-arm-none-eabi libnewlib-arm-none-eabi libstdc++-arm-none-eabi-newlib qemu-system-arm
  clang libclang-rt-14-dev
  python3-dev python3-numpy python3-pytest pybind11-dev
  umockdev libumockdev-dev
  libcpp-httplib-dev chromium chromium-driver python3-selenium
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup-deps: all ${#packages[@]} packages already installed"
  exit 0
fi

echo "setup-deps: installing ${missing[*]}"
sudo_cmd=()
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || { echo "setup-deps: need root (or sudo) to install: ${missing[*]}" >&2; exit 1; }
  sudo_cmd=(sudo)
fi
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "setup-deps: done"
