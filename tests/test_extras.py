"""A companion board installs lqgo without its extras: the daemon's commands work without any of
the extras' modules, and a command that needs one says which extra to install (exit status 2)
before it does anything. The extras are hidden from a child process by an import hook, as if never
installed; one child runs every command (``companion.cli.main`` in turn)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from companion.cli import EXIT_MISSING_EXTRA, EXTRA_OF_MODULE

BOARD = [("companion", "--help"), ("mission", "validate", "mission/data/3-window.json"), ("keygen", "--help")]
GROUND = [
    (("sim", "--port", "0"), "sim"),
    (("fly", "3-window", "--no-record"), "sim"),
    (("replay", "x.tlog"), "view"),
]

HIDE = f"""
import contextlib, importlib.abc, io, json, sys
HIDDEN = {sorted(EXTRA_OF_MODULE)!r}
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in HIDDEN:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Hide())
import companion.daemon  # the daemon and everything it flies with
from companion.cli import main
done = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as exc:  # argparse's --help
            status = exc.code
    done.append([status, err.getvalue()])
print(json.dumps(done))
"""


@pytest.fixture(scope="module")
def without_extras() -> list[tuple[int, str]]:
    argvs = [list(a) for a in BOARD] + [list(a) for a, _ in GROUND]
    child = subprocess.run(
        [sys.executable, "-c", HIDE, json.dumps(argvs)],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return [tuple(r) for r in json.loads(child.stdout)]


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(BOARD)), ids=[a[0] for a in BOARD])
def test_the_boards_commands_need_no_extra(without_extras, index):
    status, stderr = without_extras[index]
    assert status == 0, stderr


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(GROUND)), ids=[a[0][0] for a in GROUND])
def test_a_command_says_which_extra_it_needs(without_extras, index):
    status, stderr = without_extras[len(BOARD) + index]
    assert status == EXIT_MISSING_EXTRA, stderr
    assert f"pip install 'lqgo[{GROUND[index][1]}]'" in stderr
    assert "Traceback" not in stderr
