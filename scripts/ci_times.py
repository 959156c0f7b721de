#!/usr/bin/env python3
"""Where CI's time goes: each stage of .ci/run against its budget (docs/ci.md), each build by kind of step,
each ctest label, and the slowest steps and tests.

  scripts/ci_times.py                       the last .ci/run (build/ci/stages.tsv and the logs beside it)
  scripts/ci_times.py --build build/default  one build tree only: its compile and link times

Reads what the run left: build/ci/stages.tsv (stage, seconds, exit code; written by .ci/run), each build
tree's .ninja_log (the time of every compile and link of its last build) and each stage's log (ctest's
'Label Time Summary'). Exits 1 when a stage is over its budget, so a change that costs CI time shows it.
"""
import argparse
import collections
import os
import re
import sys

# Seconds each stage of .ci/run may take on a fresh 2-core machine; docs/ci.md gives the figures measured.
# They add up to the 1800 s that CI allows itself (the hard limit is 5400 s).
BUDGET_S = {
    "setup": 90,
    "build default": 510,
    "test default": 270,
    "build asan": 660,
    "test asan": 180,
    "fuzz": 90,
}
TOTAL_BUDGET_S = 1800


def step_kind(output):
    """The kind of one ninja step, from its output path."""
    if not output.endswith(".o"):
        if "magtrack_firmware" in output:
            return "firmware image (cross build)"
        if output.endswith(".a"):
            return "archive"
        return "link (+ test discovery)"
    for prefix, kind in (("libmagtrack/", "compile: library"), ("tools/", "compile: tools"),
                         ("tests/", "compile: tests"), ("firmware-host/", "compile: firmware (host)"),
                         ("python/", "compile: python module"), ("bench/", "compile: benchmarks"),
                         ("examples/", "compile: examples")):
        if output.startswith(prefix):
            return kind
    return "compile: other"


def read_ninja_log(build_dir):
    """[(seconds, output)] of the last build in build_dir (ninja log v5: start, end, mtime, output, hash)."""
    path = os.path.join(build_dir, ".ninja_log")
    if not os.path.exists(path):
        return None
    steps = {}
    with open(path) as f:
        for line in f:
            if line.startswith("#"):
                continue
            fields = line.rstrip("\n").split("\t")
            if len(fields) < 4:
                continue
            start, end, output = int(fields[0]), int(fields[1]), fields[3]
            steps[output] = (end - start) / 1000.0
    # Outputs of one command (an executable and its test list) appear once each with the same time: keep one.
    seen = set()
    out = []
    for output, seconds in steps.items():
        key = re.sub(r"\[1\]_tests\.cmake$", "", output)
        if key in seen:
            continue
        seen.add(key)
        out.append((seconds, output))
    return out


def report_build(build_dir, top):
    steps = read_ninja_log(build_dir)
    if steps is None:
        print(f"  {build_dir}: no .ninja_log")
        return
    kinds = collections.defaultdict(lambda: [0.0, 0])
    for seconds, output in steps:
        k = kinds[step_kind(output)]
        k[0] += seconds
        k[1] += 1
    total = sum(s for s, _ in steps)
    print(f"  {build_dir}: {len(steps)} steps, {total:.0f} s of compiler and linker time (on 2 cores about half "
          f"of that in wall time)")
    for kind, (seconds, n) in sorted(kinds.items(), key=lambda kv: -kv[1][0]):
        print(f"    {kind:<28} {seconds:7.0f} s  {n:4d} steps")
    print(f"    slowest {top}:")
    for seconds, output in sorted(steps, reverse=True)[:top]:
        print(f"      {seconds:6.1f} s  {output}")


def report_tests(log_path, top):
    """ctest's label summary and its slowest tests, from a stage's log."""
    if not os.path.exists(log_path):
        return
    labels = []
    tests = []
    in_labels = False
    with open(log_path, errors="replace") as f:
        for line in f:
            if line.startswith("Label Time Summary"):
                in_labels = True
                continue
            if in_labels:
                m = re.match(r"^(\S+)\s+=\s+([0-9.]+) sec\*proc \((\d+) tests?\)", line)
                if m:
                    labels.append((m.group(1), float(m.group(2)), int(m.group(3))))
                    continue
                in_labels = False
            m = re.search(r"Test +#\d+: (\S+) \.+.*?([0-9.]+) sec$", line)
            if m:
                tests.append((float(m.group(2)), m.group(1)))
    if labels:
        print(f"  tests by label (seconds summed over processes; a test has one or more labels):")
        for name, seconds, n in labels:
            print(f"    {name:<14} {seconds:7.1f} s  {n:4d} tests")
    if tests:
        print(f"  slowest {top} tests:")
        for seconds, name in sorted(tests, reverse=True)[:top]:
            print(f"    {seconds:6.1f} s  {name}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ci-dir", default="build/ci", help="what .ci/run wrote (default build/ci)")
    ap.add_argument("--build", action="append", help="report this build tree only (may repeat)")
    ap.add_argument("--top", type=int, default=8, help="how many of the slowest steps and tests to list")
    args = ap.parse_args()

    if args.build:
        for b in args.build:
            report_build(b, args.top)
        return 0

    stages_path = os.path.join(args.ci_dir, "stages.tsv")
    if not os.path.exists(stages_path):
        print(f"ci_times: {stages_path} not found: run .ci/run first (or pass --build DIR)", file=sys.stderr)
        return 2
    stages = []
    with open(stages_path) as f:
        for line in f:
            name, seconds, rc = line.rstrip("\n").split("\t")
            stages.append((name, float(seconds), int(rc)))

    over = False
    total = sum(s for _, s, _ in stages)
    print(f"{'stage':<16} {'seconds':>8} {'budget':>7}  result")
    for name, seconds, rc in stages:
        budget = BUDGET_S.get(name)
        flag = ""
        if budget is not None and seconds > budget:
            flag = "  OVER BUDGET"
            over = True
        result = "ok" if rc == 0 else f"exit {rc}"
        print(f"{name:<16} {seconds:8.0f} {budget if budget is not None else '-':>7}  {result}{flag}")
    print(f"{'total':<16} {total:8.0f} {TOTAL_BUDGET_S:>7}" + ("  OVER BUDGET" if total > TOTAL_BUDGET_S else ""))
    over = over or total > TOTAL_BUDGET_S

    for name, _, _ in stages:
        kind, _, preset = name.partition(" ")
        print(f"\n{name}:")
        if kind == "build":
            report_build(os.path.join("build", preset), args.top)
        elif kind in ("test", "fuzz"):
            report_tests(os.path.join(args.ci_dir, name.replace(" ", "-") + ".log"), args.top)
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
