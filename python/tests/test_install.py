"""cmake --install puts the package into the prefix's site-packages; it imports and runs from there with
no LD_LIBRARY_PATH (libmagtrack is linked in statically)."""
import os
import pathlib
import subprocess
import sys

import pytest

from conftest import run


def test_installed_package_imports_without_library_path(tmp_path):
    build = os.environ.get("MAGTRACK_BUILD_DIR")
    cmake = os.environ.get("CMAKE_COMMAND", "cmake")
    site = os.environ.get("MAGTRACK_PYTHON_INSTALL_DIR")
    if not build or not site:
        pytest.skip("MAGTRACK_BUILD_DIR / MAGTRACK_PYTHON_INSTALL_DIR not set (run through ctest)")
    prefix = tmp_path / "prefix"
    run(cmake, "--install", build, "--component", "python", "--prefix", prefix)
    package = prefix / site / "magtrack"
    assert (package / "__init__.pyi").exists() and (package / "py.typed").exists()
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "PYTHONPATH")}
    env["PYTHONPATH"] = str(prefix / site)
    script = ("import magtrack as mt; rows = mt.track(simulate='circle', frames=20); "
              "print(mt.__file__); print(int(rows['ok'].sum()))")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp_path,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    where, ok = result.stdout.split()
    assert pathlib.Path(where).resolve().is_relative_to(prefix.resolve())
    assert int(ok) == 20
    # Nothing of the build tree is needed: the extension depends on system libraries only.
    extension = next(package.glob("_core*.so"))
    ldd = subprocess.run(["ldd", str(extension)], capture_output=True, text=True, env=env).stdout
    assert "not found" not in ldd and "libmagtrack" not in ldd
