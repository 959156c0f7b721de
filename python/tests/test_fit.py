"""mt.fit and mt.cramer_rao_bound against the physics: the library's field model against an independent
formula, the scatter of the fits against the Cramer-Rao bound, chi2/dof against its distribution."""
import numpy as np
import pytest

import magtrack as mt

MU0_4PI = 1e-7


def dipole_field(sensors, position, moment, background):
    """B = mu0 / (4 pi) (3 r (m . r) / r^5 - m / r^3) + B0 at every sensor (K, 3), written out here."""
    r = sensors - position
    d = np.linalg.norm(r, axis=1)[:, None]
    return MU0_4PI * (3.0 * r * (r @ moment)[:, None] / d**5 - moment / d**3) + background


def numeric_bound(sensors, position, moment, background, sigma):
    """The Cramer-Rao covariance of (position, moment, background) by central differences of dipole_field."""
    theta = np.concatenate([position, moment, background])
    steps = np.array([1e-7] * 3 + [1e-9] * 3 + [1e-10] * 3)
    jac = np.empty((sensors.size, 9))
    for j in range(9):
        up, down = theta.copy(), theta.copy()
        up[j] += steps[j]
        down[j] -= steps[j]
        f = lambda t: dipole_field(sensors, t[:3], t[3:6], t[6:]).ravel()  # noqa: E731
        jac[:, j] = (f(up) - f(down)) / (2 * steps[j])
    return np.linalg.inv(jac.T @ jac / sigma**2)


def test_field_model_matches_the_dipole_formula(paper):
    sim = mt.simulate("static", frames=5, seed=1, noise_ut=0.0)
    for i in range(5):
        expected = dipole_field(paper.positions, sim.position[i], sim.moment[i], sim.background[i])
        np.testing.assert_allclose(sim.true_field[i], expected, rtol=1e-12, atol=1e-18)


def test_cramer_rao_bound_matches_numeric_fisher_information(paper):
    p, m, b = np.array([3e-3, -2e-3, 25e-3]), np.array([1e-3, 0.5e-3, 1.2e-3]), np.array([5e-6, 20e-6, -42e-6])
    bound = mt.cramer_rao_bound(paper, p, m, b, noise_ut=0.15)
    cov = numeric_bound(paper.positions, p, m, b, 0.15e-6)
    np.testing.assert_allclose(bound["sigma_position"], np.sqrt(np.diag(cov)[:3]), rtol=1e-5)
    np.testing.assert_allclose(bound["sigma_moment"], np.sqrt(np.diag(cov)[3:6]), rtol=1e-5)
    np.testing.assert_allclose(bound["sigma_background"], np.sqrt(np.diag(cov)[6:]), rtol=1e-5)
    assert bound["covariance"].shape == (9, 9) and bound["parameters"] == 9
    # Known |m| removes a parameter: the bound can only shrink.
    known = mt.cramer_rao_bound(paper, p, m, b, noise_ut=0.15, moment_model="known")
    assert known["parameters"] == 8 and known["position"] <= bound["position"]


def test_fit_scatter_is_the_cramer_rao_bound(paper):
    # A magnet held still, 4000 independent noisy frames, the fit's own noise model: the estimator is
    # efficient, so the scatter of each position coordinate is the bound (sample std error ~ 1/sqrt(2N) = 1.1 %).
    n = 4000
    sim = mt.simulate("static", frames=n, seed=7, wire=False)
    rows = mt.fit(paper, sim.fields, noise_ut=0.15)
    assert rows.shape == (n,) and rows["ok"].all()
    bound = mt.cramer_rao_bound(paper, sim.position[0], sim.moment[0], sim.background[0], noise_ut=0.15)
    err = rows["position"] - sim.position
    np.testing.assert_allclose(err.std(axis=0), bound["sigma_position"], rtol=0.06)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * bound["sigma_position"] / np.sqrt(n))
    # The reported sigmas are the bound at the estimate.
    np.testing.assert_allclose(np.median(rows["sigma_position"], axis=0), bound["sigma_position"], rtol=0.02)
    # chi2 / dof with 24 - 9 = 15 dof: mean 1, standard error sqrt(2 / 15 / N).
    assert rows["chi2_per_dof"].mean() == pytest.approx(1.0, abs=4 * np.sqrt(2 / 15 / n))


def test_fit_warm_start_and_cold_start_agree(paper):
    sim = mt.simulate("circle", frames=300, seed=2, wire=False)
    cold = mt.fit(paper, sim.fields)
    warm = mt.fit(paper, sim.fields, start=(sim.position[0], sim.moment[0], sim.background[0]))
    assert cold["cold_start"][0] and not cold["cold_start"][1:].any()
    assert not warm["cold_start"].any()
    assert cold["ok"].all() and warm["ok"].all()
    np.testing.assert_allclose(cold["position"][1:], warm["position"][1:], atol=1e-9)
    assert list(cold["seq"]) == list(range(300))


def test_fit_known_moment_and_fixed_background(paper):
    sim = mt.simulate("static", frames=50, seed=3, wire=False)
    m = float(np.linalg.norm(sim.moment[0]))
    rows = mt.fit(paper, sim.fields, moment="known", moment_magnitude=m, background="fixed",
                  background_vector=sim.background[0])
    assert rows["ok"].all()
    np.testing.assert_allclose(np.linalg.norm(rows["moment"], axis=1), m, rtol=1e-9)
    np.testing.assert_array_equal(rows["background"], np.broadcast_to(sim.background[0], (50, 3)))


def test_fit_missing_sensors(paper):
    sim = mt.simulate("static", frames=20, seed=4, wire=False)
    fields = sim.fields.copy()
    fields[:, 6] = np.nan
    with pytest.raises(mt.InvalidInputError, match=r"fields\[0, 6\] is not finite.*valid="):
        mt.fit(paper, fields)
    valid = np.isfinite(fields).all(axis=2)
    rows = mt.fit(paper, fields, valid=valid)
    assert rows["ok"].all()
    err = np.linalg.norm(rows["position"] - sim.position, axis=1)
    assert err.max() < 5 * np.linalg.norm(
        mt.cramer_rao_bound(paper, sim.position[0], sim.moment[0], sim.background[0], valid=valid[0])["sigma_position"])


def test_fit_errors(paper):
    good = np.zeros((3, 8, 3))
    with pytest.raises(mt.InvalidInputError, match=r"fields: expected shape \(N, 8, 3\).*got \(3, 8\)"):
        mt.fit(paper, np.zeros((3, 8)))
    with pytest.raises(ValueError, match="fields: expected real numbers"):
        mt.fit(paper, np.zeros((3, 8, 3), dtype=complex))
    with pytest.raises(ValueError, match="moment_magnitude"):
        mt.fit(paper, good, moment="known")
    with pytest.raises(ValueError, match="moment: expected 'free' or 'known'"):
        mt.fit(paper, good, moment="fixed")
    with pytest.raises(ValueError, match=r"valid: expected shape \(3, 8\)"):
        mt.fit(paper, good, valid=np.ones((3, 7), dtype=bool))
    with pytest.raises(ValueError, match=r"start\[1\] \(moment\): expected 3 numbers"):
        mt.fit(paper, good, start=([0, 0, 0.02], [1, 2]))
    with pytest.raises(ValueError, match="noise_ut"):
        mt.fit(paper, good, noise_ut=-1)
    with pytest.raises(mt.InvalidInputError, match="singular"):
        mt.cramer_rao_bound(paper, [0, 0, 0.02], [0, 0, 1e-3], valid=np.array([1, 1, 0, 0, 0, 0, 0, 0], dtype=bool))
