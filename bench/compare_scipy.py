#!/usr/bin/env python3
"""Compare magtrack's DipoleFit with SciPy's least_squares(method="lm") on the same synthetic frames.

Both fit the paper's 9-parameter model (Eq. 5) to the same noisy frames of a static magnet over the
paper's 3 + 5 array, each warm-started from its own previous result (the paper's method). Prints the
median time per fit of each, their ratio, and the precision of each (spread of the fitted position,
|m| and B0) next to the Cramer-Rao bound computed here from the analytic Jacobian.

  bench/compare_scipy.py [--build-dir build/release] [--frames 2000] [--z-mm 27] [--seed 1]

numpy and scipy come from PyPI into a venv inside the build folder (bench/scipy_venv.py; created on first use); the C++ side
is build/<preset>/bench/fit_frames (build it with: cmake --build --preset release --target fit_frames).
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
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--z-mm", type=float, default=27.0)
    ap.add_argument("--noise-uT", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    build_dir = pathlib.Path(args.build_dir)
    ensure_scipy(build_dir, __file__, "compare_scipy")

    import numpy as np
    from scipy.optimize import least_squares

    fit_frames = build_dir / "bench" / "fit_frames"
    if not fit_frames.exists():
        sys.exit(f"compare_scipy: {fit_frames} not found; build it: cmake --build {build_dir} --target fit_frames")

    layout = json.loads((ROOT / "examples" / "paper-3x5.json").read_text())
    sensors = np.array([s["position_mm"] for s in layout["sensors"]], dtype=float) * 1e-3  # m
    k = len(sensors)

    def model(p, sens=sensors):
        # p in SI: position (m), moment (A m^2), B0 (T) -> K x 3 field (T)
        d = sens - p[0:3]
        r = np.linalg.norm(d, axis=1)[:, None]
        m = p[3:6]
        md = d @ m
        return 1e-7 * (3 * md[:, None] * d / r**5 - m / r**3) + p[6:9]

    truth = np.array([0.0, 0.0, args.z_mm * 1e-3, 1.6e-3, 0.0, 0.0, 20e-6, -5e-6, -43e-6])
    sigma = args.noise_uT * 1e-6
    rng = np.random.default_rng(args.seed)
    clean = model(truth)
    frames = clean[None, :, :] + sigma * rng.standard_normal((args.frames, k, 3))

    # Cramer-Rao bound from a central-difference Jacobian of the whitened model at the truth.
    steps = np.array([1e-7] * 3 + [1e-9] * 3 + [1e-10] * 3)
    jac = np.empty((3 * k, 9))
    for i in range(9):
        dp = np.zeros(9)
        dp[i] = steps[i]
        jac[:, i] = ((model(truth + dp) - model(truth - dp)) / (2 * steps[i])).ravel() / sigma
    crlb = np.linalg.inv(jac.T @ jac)
    u = truth[3:6] / np.linalg.norm(truth[3:6])
    bound = {
        "sigma_r_um": np.sqrt(np.trace(crlb[0:3, 0:3])) * 1e6,
        "sigma_m_rel_pct": np.sqrt(u @ crlb[3:6, 3:6] @ u) / np.linalg.norm(truth[3:6]) * 100,
        "sigma_b0_nT": np.sqrt(np.trace(crlb[6:9, 6:9]) / 3) * 1e9,
    }

    def spread(est):
        est = np.asarray(est)
        mags = np.linalg.norm(est[:, 3:6], axis=1)
        return {
            "sigma_r_um": np.sqrt(np.sum(np.var(est[:, 0:3], axis=0, ddof=1))) * 1e6,
            "sigma_m_rel_pct": np.std(mags, ddof=1) / np.mean(mags) * 100,
            "sigma_b0_nT": np.sqrt(np.mean(np.var(est[:, 6:9], axis=0, ddof=1))) * 1e9,
        }

    # SciPy: scaled units (mm, mA m^2, uT) as magtrack uses, warm-started frame to frame.
    scale = np.array([1e-3] * 3 + [1e-3] * 3 + [1e-6] * 3)
    guess = truth / scale
    scipy_est, scipy_ns = [], []
    for f in frames:
        def resid(q, f=f):
            return ((model(q * scale) - f) / sigma).ravel()

        t0 = time.perf_counter_ns()
        sol = least_squares(resid, guess, method="lm")
        scipy_ns.append(time.perf_counter_ns() - t0)
        guess = sol.x
        scipy_est.append(sol.x * scale)

    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "frames.txt"
        with path.open("w") as out:
            out.write(f"{k}\n")
            for s in sensors:
                out.write(" ".join(f"{v:.17g}" for v in s) + "\n")
            out.write(" ".join(f"{v:.17g}" for v in truth) + "\n")
            for f in frames:
                out.write(" ".join(f"{v:.17g}" for v in f.ravel()) + "\n")
        res = subprocess.run([str(fit_frames), str(path)], check=True, capture_output=True, text=True)
    rows = np.array([[float(x) for x in line.split()] for line in res.stdout.splitlines()])
    mt_est = rows[:, 0:9]
    mt_ns = rows[:, 12]
    mt_ok = int(rows[:, 11].sum())

    s_mt, s_sp = spread(mt_est), spread(scipy_est)
    med_mt, med_sp = float(np.median(mt_ns)), float(np.median(scipy_ns))
    print(f"{args.frames} frames, magnet at z = {args.z_mm} mm, noise {args.noise_uT} uT per axis, paper 3+5 array")
    print(f"{'':24}{'magtrack':>14}{'scipy lm':>14}{'CR bound':>14}")
    print(f"{'median time per fit':24}{med_mt / 1e3:>11.2f} us{med_sp / 1e3:>11.1f} us{'':>14}")
    for key, label in (("sigma_r_um", "sigma_r (um)"), ("sigma_m_rel_pct", "sigma_|m|/|m| (%)"),
                       ("sigma_b0_nT", "sigma_B0 per axis (nT)")):
        print(f"{label:24}{s_mt[key]:>14.3f}{s_sp[key]:>14.3f}{bound[key]:>14.3f}")
    print(f"converged: magtrack {mt_ok}/{args.frames}")
    print(f"speed ratio scipy/magtrack: {med_sp / med_mt:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
