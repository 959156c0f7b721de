#!/usr/bin/env bash
# One entry point for a new user and for CI. Every command installs missing dependencies, configures
# and builds as needed, so each works on a fresh clone.
#   scripts/dev.sh demo          build, then track a simulated magnet with magtrack-cli
#   scripts/dev.sh test [PRESET] build everything and run the whole ctest suite (default preset: default)
#   scripts/dev.sh build [PRESET]
#   scripts/dev.sh bench         release build, then the benchmarks
#   scripts/dev.sh fuzz          libFuzzer targets (clang), each run for a bounded time (18 s each, under a minute in all) under ctest
set -euo pipefail
cd "$(dirname "$0")/.."

cmd=${1:-test}
preset=${2:-default}
jobs=$(nproc 2>/dev/null || echo 2)

setup() { bash scripts/setup-deps.sh; }

# A fresh build of one preset takes about this much disk (GiB): full debug info of Ceres and Eigen templates
# in every test executable. Checked before a first build so a full disk is a clear error, not a failed link.
disk_needed_gib() {
  case "$1" in
    default | asan) echo 10 ;;
    release) echo 4 ;;
    *) echo 2 ;;
  esac
}

check_disk() {
  local p=$1 dir=build/$1 need avail
  [[ -f $dir/build.ninja ]] && return 0
  need=$(disk_needed_gib "$p")
  avail=$(df --output=avail -BG . | tail -1 | tr -dc '0-9')
  if ((avail < need)); then
    echo "scripts/dev.sh: a first build of preset '$p' needs about ${need} GiB free; $(pwd) has ${avail} GiB" >&2
    exit 1
  fi
}

build() {
  local p=$1
  shift
  check_disk "$p"
  cmake --preset "$p" -DMAGTRACK_WERROR=ON "$@" >/dev/null
  cmake --build --preset "$p" --parallel "$jobs"
}

case "$cmd" in
  build)
    setup
    build "$preset"
    ;;
  test)
    setup
    build "$preset"
    ctest --preset "$preset" --parallel "$jobs"
    ;;
  demo)
    setup
    build default
    # --force: the demo replaces the demo.csv of its last run (the one file it is documented to write).
    exec build/default/tools/magtrack-cli demo --force
    ;;
  bench)
    setup
    build release
    for b in build/release/bench/*_bench; do
      "$b" --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
    done
    ;;
  fuzz)
    setup
    cmake -S tests/fuzz -B build/fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++-14 -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
    cmake --build build/fuzz --parallel "$jobs"
    ctest --test-dir build/fuzz -L fuzz --output-on-failure
    ;;
  *)
    echo "usage: scripts/dev.sh demo | test [PRESET] | build [PRESET] | bench | fuzz" >&2
    exit 2
    ;;
esac
