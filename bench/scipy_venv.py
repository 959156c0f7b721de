"""numpy and scipy for the bench/compare_*.py scripts: from the running Python when it has them, else from a
venv inside the build folder (build_dir/scipy-venv, created on first use with numpy and scipy from PyPI),
in which the calling script is then re-run with the same arguments."""
import os
import pathlib
import subprocess
import sys


def ensure_scipy(build_dir: pathlib.Path, script: str, name: str) -> None:
    """Returns when numpy and scipy import; otherwise re-executes `script` (the caller's __file__) inside
    the venv and does not return. `name` prefixes the messages."""
    try:
        import numpy  # noqa: F401
        import scipy  # noqa: F401
        return
    except ImportError:
        pass
    venv = build_dir / "scipy-venv"
    python = venv / "bin" / "python"
    if os.environ.get("MAGTRACK_SCIPY_VENV") == "1":
        sys.exit(f"{name}: numpy/scipy still missing inside the venv")
    if not python.exists():
        print(f"{name}: creating {venv} and installing numpy, scipy from PyPI", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", "numpy", "scipy"], check=True)
    env = dict(os.environ, MAGTRACK_SCIPY_VENV="1")
    os.execve(str(python), [str(python), script, *sys.argv[1:]], env)
