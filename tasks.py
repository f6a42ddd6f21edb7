#!/usr/bin/env python3
"""Bootstrap and run the project with nothing but Python 3.11+.

    python3 tasks.py demo   # set up .venv if needed, then fly the main demo
    python3 tasks.py test   # set up .venv if needed, then lint (ruff) and run the whole test suite
    python3 tasks.py lqgo ARGS...  # any lqgo subcommand inside the venv

The virtual environment lives in ./.venv and is (re)installed whenever
pyproject.toml is newer than the install stamp.
"""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".lqgo-installed"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
DEMO = ["fly", "3-window"]


def ensure_venv() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"lqgo needs Python 3.11 or newer, this is {sys.version.split()[0]}")
    if not (BIN / "python").exists():
        print(f"creating virtual environment in {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    pyproject = ROOT / "pyproject.toml"
    if STAMP.exists() and STAMP.stat().st_mtime >= pyproject.stat().st_mtime:
        return
    print("installing lqgo and its dependencies into .venv", flush=True)
    pip = [str(BIN / "python"), "-m", "pip", "install", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "-e", f"{ROOT}[test]"], check=True)
    # numba compiles the selection's sphere and box kernels and the EKF's Kalman steps and model
    # terms once, into its on-disk cache: a minute, here, rather than in the first processes that
    # fly (companion/lqg/spheres.py, boxes.py; companion/estimation/kalman.py, model_terms.py)
    print("compiling the selection's and the EKF's kernels (numba)", flush=True)
    kernels = "import companion.lqg.spheres, companion.lqg.boxes, companion.estimation.ekf"
    subprocess.run([str(BIN / "python"), "-c", kernels], check=True, cwd=ROOT)
    STAMP.touch()


def run(args: list[str]) -> int:
    return subprocess.call(args, cwd=ROOT)


# The suite on two workers (pytest-xdist), each test group that shares a resource on one of them
# (tests/conftest.py), and the 20 slowest tests named at the end; given pytest arguments of its own
# (-n 0, a file), the caller decides
WORKERS = ["-n", "2", "--dist", "loadgroup", "--durations=20"]


def test(pytest_args: list[str]) -> int:
    """Lint and format check (ruff, configured in pyproject.toml), then pytest; fails if either does."""
    ruff = [str(BIN / "ruff")]
    lint = run([*ruff, "check", "."]) or run([*ruff, "format", "--check", "."])
    if lint:
        print(
            "ruff: fix the findings above (`.venv/bin/ruff check --fix . && .venv/bin/ruff format .`)",
            flush=True,
        )
    workers = [] if pytest_args else WORKERS
    return run([str(BIN / "python"), "-m", "pytest", "-q", *workers, *pytest_args]) or lint


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "lqgo"}:
        print(__doc__)
        return 2
    ensure_venv()
    task, rest = argv[0], argv[1:]
    if task == "demo":
        return run([str(BIN / "lqgo"), *DEMO, *rest])
    if task == "test":
        return test(rest)
    return run([str(BIN / "lqgo"), *rest])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
