#!/usr/bin/env python3
"""The Python module's speed against the same work in C++ (issue 14), from one build tree:

  fit      mt.fit over 100,000 frames of fit_bench's workload (the paper array, the magnet on the paper's
           10 mm circle in 1 mm steps, each fit warm-started from the previous one, with covariance)
           against fit_bench's BM_WarmFit9_K8 per-fit time;
  track    mt.track over a 1,000,000-frame recording against `magtrack-cli track --no-timing` on it;
  session  iterating a Session in Python (one Pose object per frame) against Session.read() (the same
           frames, no Python per frame): the per-frame cost of the Python loop.

CPU times (the process's own, so other load on a shared machine does not count), best of --repeat runs.
Usage: PYTHONPATH=build/default/python bench/python_bench.py --build-dir build/default
"""
import argparse
import json
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np


def cpu_of(fn):
    start = time.process_time()
    result = fn()
    return time.process_time() - start, result


def best(repeat, fn):
    times = []
    result = None
    for _ in range(repeat):
        t, result = cpu_of(fn)
        times.append(t)
    return min(times), result


def child_cpu(args):
    """CPU time (user + system) of a child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def fit_bench_frames(mt, n, seed=1):
    """fit_bench's frames (bench/fit_bench.cpp, run_warm): the dipole on a 10 mm circle about (0, 0, 26 mm),
    0.1 rad per frame, moment 1.6e-3 A m^2 radial, background (20, -5, -43) uT, 0.15 uT noise."""
    arr = mt.SensorArray.paper()
    a = 0.1 * np.arange(n)
    position = np.stack([10e-3 * np.cos(a), 10e-3 * np.sin(a), np.full(n, 26e-3)], axis=1)
    moment = 1.6e-3 * np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)
    background = np.array([20e-6, -5e-6, -43e-6])
    r = arr.positions[None, :, :] - position[:, None, :]
    d = np.linalg.norm(r, axis=2)[..., None]
    mr = np.einsum("nkc,nc->nk", r, moment)[..., None]
    fields = 1e-7 * (3 * r * mr / d**5 - moment[:, None, :] / d**3) + background
    fields += np.random.default_rng(seed).normal(0.0, 0.15e-6, fields.shape)
    return arr, fields, (position[0], moment[0], background)


def bench_fit(mt, build, repeat, frames):
    arr, fields, start = fit_bench_frames(mt, frames)
    t, rows = best(repeat, lambda: mt.fit(arr, fields, start=start))
    py_us = t / frames * 1e6
    out = subprocess.run([str(build / "bench" / "fit_bench"), "--benchmark_filter=BM_WarmFit9_K8$",
                          f"--benchmark_repetitions={max(repeat, 3)}", "--benchmark_format=json"],
                         check=True, capture_output=True, text=True).stdout
    runs = [b for b in json.loads(out)["benchmarks"] if b.get("run_type") == "iteration"]
    cpp_us = min(b["cpu_time"] for b in runs) / 1e3  # ns
    print(f"fit      mt.fit {frames} frames: {py_us:.2f} us per frame CPU ({rows['iterations'].mean():.2f} LM "
          f"iterations, {int(rows['ok'].sum())} converged); fit_bench BM_WarmFit9_K8: {cpp_us:.2f} us "
          f"({runs[0]['lm_iterations']:.2f} iterations); ratio {py_us / cpp_us:.2f}")


def bench_track(mt, build, repeat, frames, workdir):
    cli = build / "tools" / "magtrack-cli"
    rec = workdir / "bench.mtrec"
    subprocess.run([str(cli), "record", "--simulate", "--frames", str(frames), "-q", "-o", str(rec)], check=True)
    cli_cpu = min(child_cpu([str(cli), "track", f"rec:{rec}", "--no-timing", "-q", "-o", os.devnull])
                  for _ in range(repeat))
    t, rows = best(repeat, lambda: mt.track(f"rec:{rec}"))
    print(f"track    {frames} frames: mt.track {t:.2f} s CPU ({frames / t:,.0f} frames/s), magtrack-cli track "
          f"--no-timing -o /dev/null {cli_cpu:.2f} s ({frames / cli_cpu:,.0f} frames/s); ratio {t / cli_cpu:.2f}")
    return rec


def bench_session(mt, repeat, rec, frames):
    def iterate():
        n = 0
        with mt.Session(f"rec:{rec}", frames=frames) as s:
            for _ in s:
                n += 1
        return n

    def read():
        with mt.Session(f"rec:{rec}", frames=frames) as s:
            return len(s.read())

    t_iter, n = best(repeat, iterate)
    t_read, m = best(repeat, read)
    assert n == m == frames
    print(f"session  {frames} frames: iterating {t_iter / n * 1e6:.2f} us per frame CPU, read() "
          f"{t_read / n * 1e6:.2f} us; the Python loop costs {(t_iter - t_read) / n * 1e6:.2f} us per frame")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--build-dir", default="build/default", type=pathlib.Path)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--fit-frames", type=int, default=100_000)
    parser.add_argument("--track-frames", type=int, default=1_000_000)
    parser.add_argument("--session-frames", type=int, default=200_000)
    args = parser.parse_args()
    sys.path.insert(0, str(args.build_dir / "python"))
    import magtrack as mt

    bench_fit(mt, args.build_dir, args.repeat, args.fit_frames)
    with tempfile.TemporaryDirectory() as d:
        rec = bench_track(mt, args.build_dir, args.repeat, args.track_frames, pathlib.Path(d))
        bench_session(mt, args.repeat, rec, min(args.session_frames, args.track_frames))


if __name__ == "__main__":
    main()
