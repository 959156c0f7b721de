"""mt.Session and mt.track: iteration, batch reads, the same poses every path, stop from another thread,
Ctrl-C, no leak over 1000 sessions, and bad input."""
import os
import signal
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest

import magtrack as mt
from conftest import SESSION_NOISE_UT, tool


def test_iteration_tracks_the_simulated_magnet():
    with mt.Session(simulate="circle", frames=400, seed=2) as s:
        assert s.simulated and s.end is None
        poses = list(s)
        assert s.end == "end of stream"
        assert s.counters["frames"] == 400
    assert s.closed
    assert all(p.ok for p in poses)
    # The position error against the truth is a few Cramer-Rao sigmas at most.
    worst = max(p.error / p.crb for p in poses)
    assert worst < 5.0
    assert poses[0].cold_start and not any(p.cold_start for p in poses[1:])
    assert [p.seq for p in poses] == list(range(400))
    np.testing.assert_allclose(poses[10].time, 0.1)


def test_iteration_and_read_give_the_same_rows():
    with mt.Session(simulate="circle", frames=300, seed=5) as s:
        first = [next(s) for _ in range(100)]
        rest = s.read()
    rows = mt.track(simulate="circle", frames=300, seed=5)
    assert len(rest) == 200 and len(rows) == 300
    np.testing.assert_array_equal(rows["position"][:100], np.array([p.position for p in first]))
    np.testing.assert_array_equal(rows[100:]["position"], rest["position"])
    assert list(rows["status"][:100]) == [p.status for p in first]


def test_field_array_path_matches_the_session():
    # The Session calibrates the simulated counts and runs a Tracker; mt.track on the same calibrated fields,
    # with the Session's noise model, runs the same Tracker on the same numbers.
    sim = mt.simulate("circle", frames=500, seed=6)
    fields = sim.calibration.apply(sim.counts)
    from_fields = mt.track(fields, array=sim.array, noise_ut=SESSION_NOISE_UT)
    from_session = mt.track(simulate="circle", frames=500, seed=6)
    assert (from_fields["status"] == from_session["status"]).all()
    np.testing.assert_allclose(from_fields["position"], from_session["position"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(from_session["true_position"], sim.position, rtol=0, atol=0)


def test_stop_from_another_thread():
    s = mt.Session(simulate="static", frames=0, realtime=True)  # until stopped, 100 frames/s
    seen = []

    def consume():
        for pose in s:
            seen.append(pose.seq)

    t = threading.Thread(target=consume)
    t.start()
    while len(seen) < 5:  # frames arrive while the consumer waits without the GIL
        t.join(0.05)
    s.stop()
    t.join(30)
    assert not t.is_alive()
    assert s.end == "stopped"
    s.close()


def test_close_while_another_thread_iterates():
    s = mt.Session(simulate="static", frames=0, realtime=True)
    seen = []
    t = threading.Thread(target=lambda: seen.extend(p.seq for p in s))
    t.start()
    while len(seen) < 3:
        t.join(0.05)
    s.close()  # stops the waiting next(), waits for it, then destroys the session
    t.join(30)
    assert not t.is_alive() and s.closed and s.end == "closed"


def test_ctrl_c_interrupts_a_waiting_session():
    script = textwrap.dedent("""
        import sys, magtrack as mt
        with mt.Session(simulate="static", frames=0, realtime=True) as s:
            for i, pose in enumerate(s):
                if i == 3:
                    print("running", flush=True)
    """)
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=os.environ.copy())
    assert child.stdout.readline().strip() == "running"
    child.send_signal(signal.SIGINT)
    _, err = child.communicate(timeout=60)
    assert child.returncode != 0
    assert "KeyboardInterrupt" in err


def test_ctrl_c_with_the_default_handler_ends_the_process():
    # SIGINT left at its default (no Python handler): a waiting session does not swallow it.
    script = textwrap.dedent("""
        import signal, magtrack as mt
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        with mt.Session(simulate="static", frames=0, realtime=True) as s:
            for i, pose in enumerate(s):
                if i == 3:
                    print("running", flush=True)
    """)
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "running"
    child.send_signal(signal.SIGINT)
    child.communicate(timeout=60)
    assert child.returncode == -signal.SIGINT


def rss_bytes():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_no_leak_over_1000_sessions():
    def cycle():
        with mt.Session(simulate="static", frames=2, seed=1) as s:
            for _ in s:
                pass

    for _ in range(100):  # the allocator's pools settle
        cycle()
    before = rss_bytes()
    for _ in range(1000):
        cycle()
    grown = rss_bytes() - before
    # A session holds about 1 MB (the fit-time histogram alone is 800 kB): a leak of one per cycle would
    # grow the process by a gigabyte.
    assert grown < 16 * 2**20, f"RSS grew by {grown / 2**20:.1f} MiB over 1000 sessions"


def test_source_spec_of_the_simulated_board():
    tool("MAGTRACK_FW_SIM")  # the sim: spec runs magtrack-fw-sim (found through MAGTRACK_FW_SIM)
    rows = mt.track("sim:--scene paper-circle --seed 2", frames=60)
    assert len(rows) == 60
    assert rows["ok"][5:].all()
    radius = np.hypot(rows["position"][5:, 0], rows["position"][5:, 1])
    np.testing.assert_allclose(radius, 10e-3, atol=0.5e-3)  # the paper's 10 mm circle


def test_session_errors(tmp_path):
    with pytest.raises(mt.InvalidInputError, match="give a source spec"):
        mt.Session()
    with pytest.raises(mt.InvalidInputError, match="not both"):
        mt.Session("rec:x.mtrec", simulate="circle")
    with pytest.raises(mt.InvalidInputError, match="circle"):
        mt.Session(simulate="square")
    # The library names option fields; the module shows its own keyword arguments instead.
    with pytest.raises(mt.InvalidInputError, match=r"^rate_hz -1: must be a positive number") as bad_rate:
        mt.Session(simulate="circle", rate_hz=-1)
    assert "SimulationOptions" not in str(bad_rate.value)
    with pytest.raises(mt.InvalidInputError, match=r"^speed: must be a positive number"):
        mt.Session(simulate="circle", speed=0)
    missing = str(tmp_path / "missing.mtrec")
    with pytest.raises(FileNotFoundError, match="missing.mtrec"):
        mt.Session("rec:" + missing)
    with pytest.raises(FileNotFoundError, match="nope.json"):
        mt.track(simulate="circle", array=str(tmp_path / "nope.json"))
    with pytest.raises(FileNotFoundError, match="nocal.json"):
        mt.Session(simulate="circle", calibration=tmp_path / "nocal.json")
    with pytest.raises(mt.InvalidInputError, match="no file and no source"):
        mt.track(str(tmp_path / "nothing.mtrec"))
    with pytest.raises(ValueError, match="frames: expected an int"):
        mt.Session(simulate="circle", frames="many")
    with pytest.raises(mt.InvalidInputError, match="array"):
        mt.track(np.zeros((3, 8, 3)))
    with pytest.raises(ValueError, match="frames"):
        mt.Session(simulate="circle", frames=-1)
    s = mt.Session(simulate="circle", frames=3)
    s.close()
    assert list(s) == []
    with pytest.raises(mt.InvalidInputError, match="closed"):
        s.counters
