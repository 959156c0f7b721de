#!/usr/bin/env python3
"""Cross-checks the library's physics with formulas written out here, notebook style:

  1. the field the simulator computes at the sensors (sim.true_field) against the point-dipole formula
     B = mu0 / (4 pi) (3 r (m . r) / r^5 - m / r^3) + B0;
  2. mt.cramer_rao_bound against the inverse Fisher information J^T J / sigma^2, J by central differences
     of that formula;
  3. the scatter of mt.fit over many noisy frames of a still magnet against that bound.

Exits 1 when any check is off. PYTHONPATH=build/default/python python3 examples/python/field_model_crosscheck.py
"""
import sys

import numpy as np

import magtrack as mt

MU0_4PI = 1e-7  # T m / A


def dipole_field(sensors, position, moment, background):
    r = sensors - position
    d = np.linalg.norm(r, axis=1)[:, None]
    return MU0_4PI * (3.0 * r * (r @ moment)[:, None] / d**5 - moment / d**3) + background


def fisher_bound(sensors, position, moment, background, sigma):
    theta = np.concatenate([position, moment, background])
    steps = np.array([1e-7] * 3 + [1e-9] * 3 + [1e-10] * 3)
    jac = np.empty((sensors.size, theta.size))
    for j, h in enumerate(steps):
        up, down = theta.copy(), theta.copy()
        up[j] += h
        down[j] -= h
        jac[:, j] = (dipole_field(sensors, up[:3], up[3:6], up[6:]) -
                     dipole_field(sensors, down[:3], down[3:6], down[6:])).ravel() / (2 * h)
    return np.linalg.inv(jac.T @ jac / sigma**2)


def main():
    array = mt.SensorArray.paper()
    failures = 0

    sim = mt.simulate("static", frames=4000, seed=11, noise_ut=0.15, wire=False)
    p, m, b = sim.position[0], sim.moment[0], sim.background[0]
    model = dipole_field(array.positions, p, m, b)
    rel = np.abs(sim.true_field[0] - model).max() / np.abs(model).max()
    print(f"1. field model vs formula: largest difference {rel:.1e} of the largest component")
    failures += rel > 1e-12

    bound = mt.cramer_rao_bound(array, p, m, b, noise_ut=0.15)
    numeric = np.sqrt(np.diag(fisher_bound(array.positions, p, m, b, 0.15e-6))[:3])
    rel = np.abs(bound["sigma_position"] / numeric - 1).max()
    print(f"2. Cramer-Rao sigma(x, y, z) {np.round(bound['sigma_position'] * 1e6, 3)} um, numeric "
          f"{np.round(numeric * 1e6, 3)} um: differ by {rel:.1e}")
    failures += rel > 1e-5

    rows = mt.fit(array, sim.fields, noise_ut=0.15)
    scatter = (rows["position"] - sim.position).std(axis=0)
    ratio = scatter / bound["sigma_position"]
    print(f"3. fit scatter over {len(rows)} frames / bound: {np.round(ratio, 3)} (1 within ~{3 / np.sqrt(2 * len(rows)):.2f})")
    failures += np.abs(ratio - 1).max() > 6 / np.sqrt(2 * len(rows))

    print("all checks pass" if failures == 0 else f"{failures} check(s) failed")
    return 0 if failures == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
