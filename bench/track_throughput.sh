#!/usr/bin/env bash
# End-to-end throughput of `magtrack-cli track` from a recording (issue 5: >= 200,000 frames/s for a
# 1,000,000-frame K = 8 file on one core, output identical run to run).
#
#   bench/track_throughput.sh [BUILD_DIR] [FRAMES]      (defaults: build/release, 1000000)
#
# 1. `magtrack-cli record --simulate` makes the file (the paper array, seed 1, circle scene, 100 Hz; the
#    recording carries the geometry and the simulator's exact calibration).
# 2. `magtrack-cli track rec:FILE --no-timing -o OUT.csv` runs twice on one core (taskset -c 0 when
#    available), timed (wall and CPU time); the outputs' SHA-256 must be equal.
# 3. A third run without --no-timing prints the CLI's own split: fit time vs the rest per frame.
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build/release}
frames=${2:-1000000}
cli="$build/tools/magtrack-cli"
[[ -x "$cli" ]] || { echo "no $cli: build it first (cmake --preset release && cmake --build build/release --target magtrack-cli)" >&2; exit 2; }
pin=()
command -v taskset >/dev/null && pin=(taskset -c 0)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

"$cli" record --simulate --frames "$frames" --seed 1 -q -o "$tmp/track.mtrec"
echo "recording: $frames frames, $(stat -c %s "$tmp/track.mtrec") bytes"

declare -a hashes
# Wall time and CPU time (user + sys) of each run: on a shared machine the CPU time is the figure that
# does not depend on the other load.
TIMEFORMAT='%R %U %S'
for run in 1 2; do
  t=$({ time "${pin[@]}" "$cli" track "rec:$tmp/track.mtrec" --no-timing -q -o "$tmp/out$run.csv"; } 2>&1)
  rows=$(($(wc -l <"$tmp/out$run.csv") - 1))
  hashes[$run]=$(sha256sum "$tmp/out$run.csv" | cut -d' ' -f1)
  read -r wall user sys <<<"$t"
  awk -v r="$run" -v n="$rows" -v w="$wall" -v u="$user" -v s="$sys" \
    'BEGIN { printf "run %d: %d rows; wall %.3f s = %.0f frames/s; CPU %.3f s = %.0f frames/s\n", r, n, w, n / w, u + s, n / (u + s) }'
done
echo "sha256 run 1: ${hashes[1]}"
echo "sha256 run 2: ${hashes[2]}"
if [[ "${hashes[1]}" != "${hashes[2]}" ]]; then
  echo "FAIL: the two runs' outputs differ" >&2
  exit 1
fi
echo "outputs identical"
"${pin[@]}" "$cli" track "rec:$tmp/track.mtrec" -o "$tmp/out3.csv" 2>&1 | grep -E "fit time|fits "
