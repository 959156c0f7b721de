"""Files shared with the C++ tools: recordings written by magtrack-cli read in Python (the same frames as the
simulator, the same poses as `magtrack-cli track`, digit for digit), and files written in Python read by
magtrack-cli."""
import csv

import numpy as np
import pytest

import magtrack as mt
from conftest import run

# CSV columns of `magtrack-cli track --no-timing` (docs/cli.md) -> (row field, index, scale to the CSV unit)
COLUMNS = {
    "time_s": ("time", None, 1.0), "seq": ("seq", None, 1.0),
    "x_mm": ("position", 0, 1e3), "y_mm": ("position", 1, 1e3), "z_mm": ("position", 2, 1e3),
    "mx": ("moment", 0, 1.0), "my": ("moment", 1, 1.0), "mz": ("moment", 2, 1.0), "m_abs": ("moment_magnitude", None, 1.0),
    "b0x_uT": ("background", 0, 1e6), "b0y_uT": ("background", 1, 1e6), "b0z_uT": ("background", 2, 1e6),
    "residual_uT": ("residual_rms", None, 1e6), "chi2_dof": ("chi2_per_dof", None, 1.0),
    "sx_mm": ("sigma_position", 0, 1e3), "sy_mm": ("sigma_position", 1, 1e3), "sz_mm": ("sigma_position", 2, 1e3),
    "missing": ("missing", None, 1.0), "rejected": ("rejected", None, 1.0),
}
FORMATS = {"time_s": ".6f", "seq": ".0f", "mx": ".6e", "my": ".6e", "mz": ".6e", "m_abs": ".6e", "sx_mm": ".5f",
           "sy_mm": ".5f", "sz_mm": ".5f", "missing": ".0f", "rejected": ".0f"}


def cli_rows(cli, recording, tmp_path, *extra):
    out = tmp_path / "poses.csv"
    run(cli, "track", f"rec:{recording}", "--no-timing", "-q", "--force", "-o", out, *extra)
    with open(out) as f:
        return list(csv.DictReader(f))


def assert_same_as_cli(rows, cli_csv):
    """Every number of every row printed as the CLI prints it: the same text."""
    assert len(rows) == len(cli_csv)
    for row, line in zip(rows, cli_csv):
        assert line["status"] == row["status"]
        for name, (field, index, scale) in COLUMNS.items():
            value = row[field] if index is None else row[field][index]
            text = format(float(value) * scale, FORMATS.get(name, ".4f"))
            assert text == line[name], (name, int(row["seq"]), text, line[name])


@pytest.fixture(scope="module")
def recording(tmp_path_factory, cli):
    path = tmp_path_factory.mktemp("rec") / "circle.mtrec"
    run(cli, "record", "--simulate", "--frames", "2000", "--seed", "1", "-o", path, "-q")
    return path


def test_recording_frames_are_the_simulators(recording):
    rec = mt.Recording(str(recording))
    assert "magtrack-cli" in rec.metadata["software"]
    assert rec.array == mt.SensorArray.paper()
    frames = rec.frames()
    sim = mt.simulate("circle", frames=2000, seed=1)
    assert len(frames) == 2000 and frames.num_sensors == 8
    np.testing.assert_array_equal(frames.seq, sim.seq)
    np.testing.assert_array_equal(frames.counts, sim.counts)
    assert frames.counters["frames_rejected"] == 0
    assert "complete" in rec.stats


def test_track_recording_is_the_cli_track(recording, cli, tmp_path):
    rows = mt.track(f"rec:{recording}")
    assert rows["ok"].all()
    assert_same_as_cli(rows, cli_rows(cli, recording, tmp_path))


def test_python_files_read_by_the_cli(tmp_path, cli):
    # A recording written in Python (the simulator's wire bytes, the array and a calibration in its
    # header): magtrack-cli tracks it to the same poses as mt.track.
    sim = mt.simulate("circle", frames=500, seed=9)
    path = tmp_path / "py.mtrec"
    chunks = [sim.wire[i:i + 53 * 10] for i in range(0, len(sim.wire), 53 * 10)]
    mt.Recording.write(str(path), chunks, array=sim.array, calibration=sim.calibration, device_id="python test")
    rec = mt.Recording(str(path))
    assert rec.metadata["device_id"] == "python test"
    assert rec.calibration.to_json() == sim.calibration.to_json()
    rows = mt.track(str(path))
    assert rows["ok"].all()
    assert_same_as_cli(rows, cli_rows(cli, path, tmp_path))
    # An array and a calibration file written here, given to the CLI explicitly: the same poses again.
    sim.array.save(str(tmp_path / "array.json"))
    sim.calibration.save(str(tmp_path / "cal.json"))
    explicit = mt.track(str(path), array=str(tmp_path / "array.json"), calibration=str(tmp_path / "cal.json"))
    assert_same_as_cli(explicit, cli_rows(cli, path, tmp_path, "--array", tmp_path / "array.json",
                                          "--calibration", tmp_path / "cal.json"))
    # The same array and calibration given as objects instead of files.
    objects = mt.track(str(path), array=sim.array, calibration=sim.calibration)
    np.testing.assert_array_equal(objects["position"], explicit["position"])


def test_decode_and_encode():
    sim = mt.simulate("zsweep", frames=300, seed=3)
    frames = mt.decode(sim.wire, sensors=8, aligned=True)
    np.testing.assert_array_equal(frames.counts, sim.counts)
    assert mt.encode(sim.counts) == sim.wire
    # A flipped bit: one frame rejected by its check, the rest decoded, the gap counted.
    damaged = bytearray(sim.wire)
    damaged[53 * 100 + 7] ^= 0x04
    d = mt.decode(bytes(damaged), sensors=8, aligned=True)
    assert len(d) == 299 and d.counters["frames_rejected"] == 1 and d.counters["frames_missing"] == 1
    assert 100 not in d.seq


def test_recording_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="none.mtrec"):
        mt.Recording(str(tmp_path / "none.mtrec"))
    junk = tmp_path / "junk.mtrec"
    junk.write_bytes(b"this is not a recording")
    with pytest.raises(mt.InvalidInputError, match="junk.mtrec"):
        mt.Recording(str(junk))
    with pytest.raises(mt.InvalidInputError, match="data"):
        mt.Recording.write(str(tmp_path / "x.mtrec"), 42)
    with pytest.raises(mt.InvalidInputError, match="times_ns"):
        mt.Recording.write(str(tmp_path / "x.mtrec"), [b"a", b"b"], times_ns=[1])
    with pytest.raises(mt.InvalidInputError, match=r"counts: expected shape \(N, K, 3\)"):
        mt.encode(np.zeros((4, 3), dtype=np.int16))
