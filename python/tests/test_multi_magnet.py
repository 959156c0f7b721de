"""mt.Session(magnets=N): several magnets through the Session, as `magtrack-cli track --magnets N`: one
MultiPose per frame with a MagnetPose per identity, the same numbers as the CLI's m<i>_ columns, the
accuracy against the simulator's truth and the joint Cramer-Rao bound, a recording of the scene tracked as
the simulation, and bad input."""
import csv
import io

import numpy as np
import pytest

import magtrack as mt
from conftest import run


def cli_rows(cli, *args):
    out = run(cli, "track", *args, "--no-timing", "-q").stdout
    return list(csv.DictReader(io.StringIO(out)))


def test_two_magnets_give_one_pose_per_identity_near_the_bound():
    with mt.Session(simulate="two-magnets", frames=300, seed=3, magnets=2) as s:
        assert s.magnets == 2
        frames = list(s)
    assert len(frames) == 300
    assert all(isinstance(f, mt.MultiPose) for f in frames)
    assert [f.seq for f in frames] == list(range(300))
    assert all(len(f.magnets) == 2 and [m.identity for m in f.magnets] == [1, 2] for f in frames)
    both = [f for f in frames if f.ok and f.num_magnets == 2]
    assert len(both) >= 290
    for i in range(2):
        errors = np.array([f.magnets[i].error for f in both if np.isfinite(f.magnets[i].error)])
        bounds = np.array([f.magnets[i].crb for f in both if np.isfinite(f.magnets[i].crb)])
        assert len(errors) >= 290 and len(bounds) >= 290
        # The RMS error against the truth, within 1.2x the RMS joint bound (issue 16's requirement) times
        # the sampling margin of an RMS over 290 frames of 3-D errors: its relative spread is about
        # 1 / sqrt(2 * 3 * 290) = 2.4 %, four of which make 1.1x; 1.2 x 1.1 = 1.32.
        rms, crb = np.sqrt(np.mean(errors**2)), np.sqrt(np.mean(bounds**2))
        assert rms < 1.3 * crb, (i, rms, crb)
        assert all(f.magnets[i].truth in (1, 2) for f in both)
        m = both[-1].magnets[i]
        assert m.ok and m.status == "converged" and np.all(np.isfinite(m.position))
        np.testing.assert_allclose(np.linalg.norm(m.position - m.true_position), m.error, rtol=1e-9)
    # Identities are kept: each follows one scene magnet throughout.
    for i in range(2):
        assert len({f.magnets[i].truth for f in both}) == 1


def test_session_frames_are_the_cli_rows(cli):
    rows = cli_rows(cli, "--simulate", "--scene", "two-magnets", "--magnets", "2", "--frames", "200", "--seed", "4")
    with mt.Session(simulate="two-magnets", frames=200, seed=4, magnets=2) as s:
        frames = s.read()
    assert isinstance(frames, list) and len(frames) == len(rows) == 200
    for f, r in zip(frames, rows):
        assert int(r["seq"]) == f.seq
        assert r["status"] == f.status and int(r["magnets"]) == f.num_magnets
        for m in f.magnets:
            p = f"m{m.identity}_"
            assert r[p + "status"] == m.status
            for axis, value in zip("xyz", m.position):
                want = float(r[f"{p}{axis}_mm"])
                if np.isnan(want):
                    assert np.isnan(value)
                else:
                    assert abs(value * 1e3 - want) <= 5.1e-5, (f.seq, p, axis)
            for axis, value in zip("xyz", m.moment):
                want = float(r[f"{p}m{axis}"])
                assert (np.isnan(want) and np.isnan(value)) or abs(value - want) <= 1e-6 * abs(want) + 1e-12


def test_recorded_scene_tracks_as_the_simulation(cli, tmp_path):
    # record --scene two-magnets stores the scene's own array and the simulator's exact calibration, so
    # the recording gives the simulation's poses.
    rec = tmp_path / "two.mtrec"
    run(cli, "record", "--simulate", "--scene", "two-magnets", "--frames", "150", "--seed", "2", "-q", "-o", rec)
    with mt.Session(f"rec:{rec}", magnets=2, frame_rate_hz=100.0) as s:
        recorded = s.read()
    with mt.Session(simulate="two-magnets", frames=150, seed=2, magnets=2) as s:
        simulated = s.read()
    assert len(recorded) == len(simulated) == 150
    for a, b in zip(recorded, simulated):
        assert a.seq == b.seq and a.status == b.status and a.num_magnets == b.num_magnets
        for ma, mb in zip(a.magnets, b.magnets):
            np.testing.assert_array_equal(ma.position, mb.position)
        assert all(m.truth is None for m in a.magnets)  # a recording carries no truth


def test_bad_magnet_counts_are_refused():
    for n in (0, 5):
        with pytest.raises(mt.InvalidInputError, match="magnets"):
            mt.Session(simulate="two-magnets", frames=10, magnets=n)
