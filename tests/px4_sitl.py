"""The real PX4 firmware for the tests: PX4 SITL with its own SIH quadrotor, headless, real time.

The folder is the one ``LQGO_PX4`` names (a PX4 SITL build: ``bin/px4`` and ``etc/``, as ``make
px4_sitl_default`` leaves them in ``build/px4_sitl_default``); a test that needs it skips when it is
not set. Each instance runs in a temporary working folder of its own, with the ``px4-*`` command
links PX4's start-up script calls (one per module alias, as PX4's build makes them).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

PX4_ENV = "LQGO_PX4"
OFFBOARD_BASE_PORT = 14540  # PX4 sends its onboard link to 14540 + instance (udpin there)


def px4_folder() -> Path:
    """The PX4 SITL folder ``LQGO_PX4`` names, or skip the test saying what it needs."""
    folder = os.environ.get(PX4_ENV)
    if not folder or not (Path(folder) / "bin" / "px4").exists():
        pytest.skip(f"set {PX4_ENV} to a PX4 v1.17 SITL folder (bin/px4, etc/) to fly the real PX4 firmware")
    return Path(folder)


def _command_links(folder: Path, work: Path) -> Path:
    """``work/bin`` with the px4 binary, px4-alias.sh and a px4-<module> link for every alias in it."""
    bin_dir = work / "bin"
    bin_dir.mkdir(parents=True)
    for name in ("px4", "px4-alias.sh"):  # the start-up script sources px4-alias.sh from PATH
        shutil.copy2(folder / "bin" / name, bin_dir / name)
    aliases = (folder / "bin" / "px4-alias.sh").read_text()
    for module in re.findall(r"^alias (\w+)=", aliases, flags=re.MULTILINE):
        (bin_dir / f"px4-{module}").symlink_to("px4")
    return bin_dir


@contextlib.contextmanager
def px4_sih(instance: int = 0) -> Iterator[Path]:
    """PX4 with its SIH quadrotor (airframe 10040_sihsim_quadx) as instance ``instance`` (its
    onboard link: udpin:0.0.0.0:14540 + instance), for the length of the block: the log's path."""
    folder = px4_folder()
    work = Path(tempfile.mkdtemp(prefix="lqgo-px4-"))
    bin_dir = _command_links(folder, work)
    env = {**os.environ, "PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim"}
    env["PATH"] = f"{bin_dir}:{env.get('PATH', '')}"
    log = work / "px4.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [str(bin_dir / "px4"), "-d", "-i", str(instance), "-w", str(work), str(folder / "etc")],
            cwd=work,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    try:
        yield log
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10.0)
        shutil.rmtree(work, ignore_errors=True)
