"""Sensor arrays and calibrations: files, round trips with the C++ tools, apply() against the simulator's
truth, calibrate() against the exact calibration, and bad input."""
import json

import numpy as np
import pytest

import magtrack as mt
from conftest import SOURCE_DIR, run, tool

LSB_T = 1e-6 / 6.6  # one count at the +-500 uT range, tesla


def test_array_file_is_the_paper_array(paper):
    assert paper == mt.SensorArray.paper()
    assert paper.positions.shape == (8, 3)
    assert list(paper.ids) == list(range(8))
    for r in paper.orientations:  # rotations
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_array_round_trip(tmp_path, paper):
    path = tmp_path / "a.json"
    paper.save(str(path))
    assert mt.SensorArray.load(str(path)) == paper
    assert mt.SensorArray.from_json(paper.to_json()) == paper
    made = mt.SensorArray(paper.positions, paper.orientations, ids=list(paper.ids), name=paper.name)
    assert made == paper


def test_an_existing_file_is_replaced_only_when_asked(tmp_path, paper):
    path = tmp_path / "a.json"
    path.write_text("keep me")
    with pytest.raises(ValueError, match="already exists"):
        paper.save(str(path))
    assert path.read_text() == "keep me"
    paper.save(str(path), overwrite=True)
    assert mt.SensorArray.load(str(path)) == paper
    rec = tmp_path / "r.mtrec"
    mt.Recording.write(str(rec), b"\x00")
    with pytest.raises(ValueError, match="already exists"):
        mt.Recording.write(str(rec), b"\x01")
    mt.Recording.write(str(rec), b"\x01", overwrite=True)


def test_array_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.json"):
        mt.SensorArray.load(str(tmp_path / "nope.json"))
    text = json.loads(mt.SensorArray.paper().to_json())
    text["sensors"][3]["position"] = [0.0, 1.0]
    with pytest.raises(mt.InvalidInputError, match=r"sensors\[3\]\.position"):
        mt.SensorArray.from_json(json.dumps(text))
    with pytest.raises(ValueError, match=r"positions: expected shape \(K, 3\)"):
        mt.SensorArray(np.zeros((4, 2)))
    with pytest.raises(mt.Error, match=r"sensors\[1\].position: coincides with sensors\[0\]"):
        mt.SensorArray(np.zeros((4, 3)))  # four sensors in one place


def test_apply_exact_calibration_leaves_only_quantisation():
    # The exact calibration inverts the sensor model, so apply(counts) differs from the ideally calibrated
    # field (the same noise, no rounding) by the rounding of the counts alone: at most half a count per
    # axis, seen through T R (gains within a few %), with the spread of a uniform: LSB / sqrt 12.
    sim = mt.simulate("circle", frames=2000, seed=3)
    fields = sim.calibration.apply(sim.counts)
    assert fields.shape == sim.counts.shape and fields.dtype == np.float64
    assert np.isfinite(fields).all()
    diff = fields - sim.fields
    assert np.abs(diff).max() < 0.5 * LSB_T * 1.2
    assert diff.std() == pytest.approx(LSB_T / np.sqrt(12), rel=0.05)


def test_apply_marks_saturated_and_rejected_readings():
    sim = mt.simulate("static", frames=3, seed=1)
    counts = sim.counts.copy()
    counts[1, 2, 0] = 8191  # at full scale
    saturated = np.zeros((3, 8), dtype=bool)
    saturated[2, 5] = True
    fields = sim.calibration.apply(counts, saturated=saturated)
    bad = np.isnan(fields).any(axis=2)
    assert bad.sum() == 2 and bad[1, 2] and bad[2, 5]


def test_apply_errors():
    cal = mt.Calibration.simulated(1)
    with pytest.raises(mt.InvalidInputError, match=r"counts: expected shape \(N, 8, 3\).*got \(10, 7, 3\)"):
        cal.apply(np.zeros((10, 7, 3), dtype=np.int16))
    with pytest.raises(ValueError, match="counts: expected integer counts, got dtype float64"):
        cal.apply(np.zeros((10, 8, 3)))
    counts = np.zeros((10, 8, 3), dtype=np.int32)
    counts[4, 6, 1] = 9000
    with pytest.raises(ValueError, match=r"counts\[4, 6, 1\] = 9000: outside the 14-bit count range"):
        cal.apply(counts)
    with pytest.raises(ValueError, match=r"saturated: expected shape \(10, 8\)"):
        cal.apply(np.zeros((10, 8, 3), dtype=np.int16), saturated=np.zeros((10, 7), dtype=bool))


def test_calibrate_recovers_the_simulated_device(paper):
    acq = mt.simulate_calibration(readings=2000, seed=4)
    cal = mt.calibrate(acq["counts"], field_ut=acq["field_ut"], array=paper)
    assert cal.accepted, cal.reasons
    assert len(cal) == 8 and "accepted" in cal.summary.lower()
    # Tracking frames calibrated both ways: the estimated calibration's fields are within a fraction of the
    # noise of the exact one's (2000 readings of 0.15 uT noise fix offsets and gains to ~0.01 uT).
    sim = mt.simulate("circle", frames=200, seed=4)
    exact = acq["calibration"].apply(sim.counts)
    estimated = cal.apply(sim.counts)
    rms = np.sqrt(np.mean((estimated - exact) ** 2))
    assert rms < 0.05e-6


def test_calibrate_errors(paper):
    with pytest.raises(mt.InvalidInputError, match=r"counts: expected shape \(N, K, 3\)"):
        mt.calibrate(np.zeros((100, 8), dtype=np.int16))
    with pytest.raises(mt.InvalidInputError, match="loss"):
        mt.calibrate(np.zeros((100, 8, 3), dtype=np.int16), loss="square")
    with pytest.raises(mt.InvalidInputError, match="identical"):
        mt.calibrate(np.zeros((100, 8, 3), dtype=np.int16), field_ut=47.0)


def test_calibration_round_trip(tmp_path):
    cal = mt.Calibration.simulated(2)
    path = tmp_path / "cal.json"
    cal.save(str(path))
    back = mt.Calibration.load(str(path))
    assert back.to_json() == cal.to_json()
    np.testing.assert_array_equal(back.T, cal.T)
    with pytest.raises(FileNotFoundError, match="missing.json"):
        mt.Calibration.load(str(tmp_path / "missing.json"))
    broken = json.loads(cal.to_json())
    broken["sensors"][3]["T_tesla_per_count"][0][1] = 1e-7
    with pytest.raises(mt.InvalidInputError, match=r"sensors\[3\]\.T_tesla_per_count: not lower triangular"):
        mt.Calibration.from_json(json.dumps(broken))


def test_calibration_matches_magtrack_calibrate(tmp_path, paper):
    # The same readings through magtrack-calibrate (a CSV of counts) and mt.calibrate: the same parameters.
    calibrate_tool = tool("MAGTRACK_CALIBRATE")
    acq = mt.simulate_calibration(readings=600, seed=5)
    counts = acq["counts"]
    header = ",".join(f"s{k}{a}" for k in range(8) for a in "xyz")
    csv = tmp_path / "counts.csv"
    np.savetxt(csv, counts.reshape(len(counts), -1), fmt="%d", delimiter=",", header=header, comments="")
    out = tmp_path / "tool.json"
    run(calibrate_tool, csv, "-o", out, "--field-uT", repr(acq["field_ut"]), "--array",
        SOURCE_DIR / "examples" / "paper-3x5.json")
    from_tool = mt.Calibration.load(str(out))
    ours = mt.calibrate(counts, field_ut=acq["field_ut"], array=paper)
    np.testing.assert_allclose(from_tool.T, ours.T, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(from_tool.offsets, ours.offsets, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(from_tool.R, ours.R, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(from_tool.apply(counts[:50]), ours.apply(counts[:50]), rtol=0, atol=1e-13)
