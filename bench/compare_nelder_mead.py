#!/usr/bin/env python3
"""Compare magtrack's calibration with the paper's method (Nelder-Mead on Equations 1 and 3, SciPy).

Both calibrate the same synthetic set (issue 4's: K = 8 sensors of the paper's array, N readings at random
attitudes in the 46.6 uT default field, noise 0.15 uT, offsets ~300 nT, gains +-3 %, non-orthogonality and
mounting up to 3 deg; B0 given), written by build/<preset>/bench/calibration_set together with the exact
truth and magtrack's own time and errors. The paper's method, as Section 5 describes it:
  Eq. 1, per sensor: O (3) and the lower-triangular T (6) minimising sum_n (B0^2 - |T (V_n - O)|^2)^2 with
         scipy.optimize.minimize(method="Nelder-Mead"), started from the min/max box of the readings;
  Eq. 3, per sensor k >= 1: the three Euler angles of R_k minimising sum_n |b_0,n - R_k b_k,n|^2, the same way,
         started from 0.
Prints the CPU time of each method and its worst error over the sensors against the truth (offset, gain,
non-orthogonality, rotation), side by side.

  bench/compare_nelder_mead.py [--build-dir build/release] [--readings 2000] [--seed 1000]

numpy and scipy come from PyPI into the venv inside the build folder (bench/scipy_venv.py, shared with
bench/compare_scipy.py; created on first use); build the C++ side with: cmake --build --preset release --target calibration_set
"""
import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
from scipy_venv import ensure_scipy  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build-dir", default=str(ROOT / "build" / "release"))
    ap.add_argument("--readings", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--max-evaluations", type=int, default=40000, help="Nelder-Mead budget per problem")
    args = ap.parse_args()
    build_dir = pathlib.Path(args.build_dir)
    ensure_scipy(build_dir, __file__, "compare_nelder_mead")

    import numpy as np
    from scipy.optimize import minimize

    exe = build_dir / "bench" / "calibration_set"
    if not exe.exists():
        sys.exit(f"compare_nelder_mead: {exe} not found; build it: cmake --build {build_dir} --target calibration_set")

    with tempfile.TemporaryDirectory() as tmp:
        res = subprocess.run([str(exe), "--out-dir", tmp, "--readings", str(args.readings), "--seed", str(args.seed)],
                             check=True, capture_output=True, text=True)
        magtrack = json.loads(res.stdout)
        truth = json.loads((pathlib.Path(tmp) / "truth.json").read_text())
        counts = np.loadtxt(pathlib.Path(tmp) / "counts.csv", delimiter=",", skiprows=1)
    b0 = truth["b0_ut"]
    lsb = truth["lsb_per_ut"]
    k_count = counts.shape[1] // 3
    v = [counts[:, 3 * k:3 * k + 3] for k in range(k_count)]

    def lower(p):
        return np.array([[p[0], 0.0, 0.0], [p[1], p[2], 0.0], [p[3], p[4], p[5]]])

    def euler(a):  # R = Rz(psi) Ry(theta) Rx(phi), a = (phi, theta, psi): the convention of calibration.hpp
        cx, sx, cy, sy, cz, sz = np.cos(a[0]), np.sin(a[0]), np.cos(a[1]), np.sin(a[1]), np.cos(a[2]), np.sin(a[2])
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        return rz @ ry @ rx

    opts = {"maxiter": args.max_evaluations, "maxfev": args.max_evaluations, "xatol": 1e-9, "fatol": 1e-9,
            "adaptive": True}
    t0 = time.process_time()  # CPU time, as calibration_set measures magtrack's: fair on a busy machine
    fits, evaluations, converged = [], 0, 0
    for k in range(k_count):
        x = v[k]
        lo, hi = x.min(axis=0), x.max(axis=0)
        o0 = (lo + hi) / 2
        d0 = 2 * b0 / (hi - lo)  # uT per count

        def eq1(p, x=x):
            b = (x - p[0:3]) @ lower(p[3:9]).T
            return np.sum((b0 * b0 - np.sum(b * b, axis=1)) ** 2)

        p0 = np.array([*o0, d0[0], 0.0, d0[1], 0.0, 0.0, d0[2]])
        sol = minimize(eq1, p0, method="Nelder-Mead", options=opts)
        evaluations += sol.nfev
        converged += int(sol.success)
        t = lower(sol.x[3:9])
        t[np.diag(t) < 0] *= -1  # the positive-diagonal representative (same |T (V - O)|)
        fits.append((sol.x[0:3], t))
    b = [(v[k] - fits[k][0]) @ fits[k][1].T for k in range(k_count)]
    rotations = [np.eye(3)]
    for k in range(1, k_count):
        def eq3(a, k=k):
            return np.sum((b[0] - b[k] @ euler(a).T) ** 2)

        sol = minimize(eq3, np.zeros(3), method="Nelder-Mead", options=opts)
        evaluations += sol.nfev
        converged += int(sol.success)
        rotations.append(euler(sol.x))
    nm_seconds = time.process_time() - t0

    # Errors against the truth, defined as in tests/slow/calibration_accuracy_test.cpp.
    off = gain = non = rot = 0.0
    for k in range(k_count):
        s = truth["sensors"][k]
        t_true, o_true = np.array(s["T"]), np.array(s["O"])
        o_fit, t_fit = fits[k]
        off = max(off, np.max(np.abs(t_true @ (o_fit - o_true))) * 1e9)
        inv = np.linalg.inv(t_fit)  # counts per uT
        g = np.linalg.norm(inv, axis=1) / lsb
        gain = max(gain, np.max(np.abs(g - np.array(s["gain"]))) * 100)
        dirs = inv / np.linalg.norm(inv, axis=1)[:, None]
        nonorth = np.degrees(np.arcsin([dirs[1, 0], dirs[2, 0], dirs[2, 1]]))
        non = max(non, np.max(np.abs(nonorth - np.array(s["non_orthogonality_deg"]))))
        r_err = rotations[k].T @ np.array(s["R_rel"])
        rot = max(rot, np.degrees(np.arccos(np.clip((np.trace(r_err) - 1) / 2, -1, 1))))

    problems = 2 * k_count - 1
    print(f"K = {k_count}, N = {counts.shape[0]} readings, seed {truth['seed']}, B0 = {b0:.3f} uT given; "
          f"worst sensor, against the truth")
    print(f"{'':26}{'magtrack':>14}{'Nelder-Mead':>14}{'issue bound':>14}")
    print(f"{'CPU time (calibration)':26}{magtrack['time_ms_median']:>11.1f} ms{nm_seconds * 1e3:>11.0f} ms{'':>14}")
    for label, mt, nm, bound in (("offset (nT)", magtrack["offset_nT"], off, 20.0),
                                 ("gain (%)", magtrack["gain_pct"], gain, 0.05),
                                 ("non-orthogonality (deg)", magtrack["nonorth_deg"], non, 0.05),
                                 ("rotation (deg)", magtrack["rotation_deg"], rot, 0.05)):
        print(f"{label:26}{mt:>14.4f}{nm:>14.4f}{bound:>14.2f}")
    print(f"Nelder-Mead: {evaluations} function evaluations over {problems} problems, {converged} of {problems} "
          f"converged (budget {args.max_evaluations} each); magtrack time = median of {magtrack['repeats']} runs")
    print(f"speed ratio Nelder-Mead / magtrack: {nm_seconds * 1e3 / magtrack['time_ms_median']:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
