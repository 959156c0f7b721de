#!/usr/bin/env python3
"""The whole flow in numpy: simulate a calibration acquisition (the board turned by hand in the earth's
field), calibrate from it, simulate the paper's circle experiment, calibrate its counts, track them, and
compare the poses with the simulator's truth and the Cramer-Rao bound. Plots with matplotlib when it is
installed (--plot FILE.png), otherwise prints only.

    PYTHONPATH=build/default/python python3 examples/python/simulate_calibrate_track.py
"""
import argparse
import sys

import numpy as np

import magtrack as mt


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--plot", help="write a plot of the track to this PNG (needs matplotlib)")
    args = parser.parse_args()

    array = mt.SensorArray.paper()

    # 1. Calibrate: 2000 readings of the device with this seed's sensor errors, turned through random attitudes.
    acquisition = mt.simulate_calibration(readings=2000, seed=args.seed)
    calibration = mt.calibrate(acquisition["counts"], field_ut=acquisition["field_ut"], array=array)
    print(calibration.summary)
    if not calibration.accepted:
        sys.exit("calibration rejected: " + "; ".join(calibration.reasons))

    # 2. Track: the same device on the paper's 10 mm circle, counts -> field (T) -> poses.
    sim = mt.simulate("circle", frames=args.frames, seed=args.seed)
    fields = calibration.apply(sim.counts)
    valid = np.isfinite(fields).all(axis=2)
    # The noise model: the sensors' 0.15 uT plus the rounding of the counts (1 LSB uniform).
    noise_ut = float(np.hypot(0.15, (1.0 / calibration.lsb_per_ut) / np.sqrt(12.0)))
    poses = mt.track(fields, array=array, valid=valid, time=sim.time, noise_ut=noise_ut)

    # 3. Compare with the truth and with the Cramer-Rao bound at the true poses.
    good = poses["ok"]
    error = np.linalg.norm(poses["position"] - sim.position, axis=1)[good]
    bound = np.array([mt.cramer_rao_bound(array, p, m, b, noise_ut=noise_ut)["position"]
                      for p, m, b in zip(sim.position[good], sim.moment[good], sim.background[good])])
    rms = np.sqrt(np.mean(error**2))
    print(f"{good.sum()} of {len(poses)} frames tracked; position RMS error {rms * 1e3:.4f} mm, "
          f"mean Cramer-Rao bound {bound.mean() * 1e3:.4f} mm (ratio {rms / bound.mean():.2f})")

    if args.plot:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("matplotlib is not installed: no plot")
            return
        fig, ax = plt.subplots(figsize=(5, 5))
        ax.plot(sim.position[:, 0] * 1e3, sim.position[:, 1] * 1e3, "k-", lw=0.8, label="truth")
        ax.plot(poses["position"][good, 0] * 1e3, poses["position"][good, 1] * 1e3, ".", ms=2, label="tracked")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
        ax.legend()
        fig.savefig(args.plot, dpi=120)
        print(f"plot written to {args.plot}")


if __name__ == "__main__":
    main()
