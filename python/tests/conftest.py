"""Shared fixtures: the source tree, the C++ tools (paths from ctest's environment) and the paper array."""
import os
import pathlib
import subprocess

import numpy as np
import pytest

import magtrack as mt

SOURCE_DIR = pathlib.Path(os.environ.get("MAGTRACK_SOURCE_DIR", pathlib.Path(__file__).resolve().parents[2]))

# The noise model a Session uses for the simulated device: 0.15 uT white noise plus the quantisation of
# one count (1/6.6 uT, uniform: LSB / sqrt 12).
SESSION_NOISE_UT = float(np.sqrt(0.15**2 + (1.0 / 6.6) ** 2 / 12.0))


def tool(name):
    """The path of a C++ tool ctest told us about; the test is skipped when the build has none."""
    path = os.environ.get(name)
    if not path or not os.path.exists(path):
        pytest.skip(f"{name} is not set (run the tests through ctest, which sets it)")
    return path


def run(*args, **kwargs):
    """Runs a tool; a failure shows its stderr."""
    result = subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=600, **kwargs)
    assert result.returncode == 0, f"{args[0]} failed ({result.returncode}):\n{result.stderr}"
    return result


@pytest.fixture(scope="session")
def paper():
    return mt.SensorArray.load(str(SOURCE_DIR / "examples" / "paper-3x5.json"))


@pytest.fixture(scope="session")
def cli():
    return tool("MAGTRACK_CLI")
