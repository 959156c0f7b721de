#!/usr/bin/env bash
# Regenerates the pictures in docs/images/ from the built tools: a run (magtrack-cli plot), a precision
# map (magtrack-cli plan --format svg) and a calibration report (magtrack-calibrate --report) of the
# virtual device, each SVG rendered to PNG by headless Chromium (Debian `chromium`, scripts/setup-deps.sh).
# Not part of CI; run it after changing a picture and commit the PNGs (each must stay under 150 KB).
#
#   scripts/render-doc-images.sh [BUILD_DIR]        (default: build/default)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$(cd "${1:-$root/build/default}" && pwd)"
out="$root/docs/images"
export PATH="$build/tools:$build/firmware-host:$PATH"
for tool in magtrack-cli magtrack-calibrate magtrack-fw-sim chromium; do
  command -v "$tool" >/dev/null || { echo "render-doc-images: $tool not found (build the tools; chromium: scripts/setup-deps.sh)" >&2; exit 1; }
done

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir -p "$out"

# render SVG PNG: the SVG's own width and height are the window; drawn at 80 % scale to keep the PNG small.
render() {
  local svg="$1" png="$2" w h
  w=$(grep -o -m1 'width="[0-9.]*"' "$svg" | head -1 | tr -dc '0-9.')
  h=$(grep -o -m1 'height="[0-9.]*"' "$svg" | head -1 | tr -dc '0-9.')
  w=$(awk -v v="$w" 'BEGIN { printf "%.0f", v }')
  h=$(awk -v v="$h" 'BEGIN { printf "%.0f", v }')
  chromium --headless --no-sandbox --disable-gpu --hide-scrollbars --force-device-scale-factor=0.8 \
    --window-size="$w,$h" --screenshot="$png" "file://$svg" >/dev/null 2>&1
  local size
  size=$(stat -c %s "$png")
  echo "render-doc-images: $png ($((size / 1024)) KB, ${w}x${h})"
  [ "$size" -lt 153600 ] || { echo "render-doc-images: $png is over 150 KB" >&2; exit 1; }
}

cd "$work"
magtrack-cli track --simulate --scene circle --frames 300 --truth --no-timing -q -o poses.csv
magtrack-cli plot poses.csv -o run.svg
render "$work/run.svg" "$out/plot-run.png"

magtrack-cli plan --z-mm 20:40:10 --format svg -o plan.svg
render "$work/plan.svg" "$out/plan-precision-map.png"

magtrack-cli acquire -d 'sim:--scene tumble --field-uT 48.2 --speed 50 --eeprom dev.eeprom' --rate 10 --wait >/dev/null
magtrack-cli download -d 'sim:--eeprom dev.eeprom' -o cal.bin >/dev/null
magtrack-calibrate cal.bin --field-uT 48.2 --report cal.svg >/dev/null
render "$work/cal.svg" "$out/calibration-report.png"
