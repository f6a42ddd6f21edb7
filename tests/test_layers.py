"""The architecture as a test: import-linter's contracts in pyproject.toml (docs/architecture.md).

The first test checks the tree as it is; the second plants a wrong-way import (the core reaching
up into the daemon) in a copy of the tree and expects the layering check to fail on it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("companion", "mission", "sim_vehicle")


def lint_imports(tree: Path) -> subprocess.CompletedProcess[str]:
    """import-linter over the packages found first on PYTHONPATH=tree, with tree's contracts."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    code = "import sys; from importlinter.cli import lint_imports as lint; sys.exit(lint(no_cache=True))"
    return subprocess.run(
        [sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True, timeout=120
    )


@pytest.mark.slow
def test_every_layer_contract_is_kept() -> None:
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.slow
def test_a_wrong_way_import_breaks_the_layers(tmp_path: Path) -> None:
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    gains = tmp_path / "companion" / "lqg" / "gains.py"
    gains.write_text(
        gains.read_text() + "\nimport companion.daemon  # noqa: E402,F401  (the core reaching up)\n"
    )
    result = lint_imports(tmp_path)
    assert result.returncode != 0
    assert "companion.lqg.gains -> companion.daemon" in result.stdout, result.stdout
    assert "BROKEN" in result.stdout
