"""The real autopilot firmware for the tests, free running with its own physics, in real time:
PX4 SITL with its SIH quadrotor, headless, and ArduCopter SITL with its own quad model.

The firmware is what ``LQGO_PX4`` names (a PX4 SITL build: ``bin/px4`` and ``etc/``, as ``make
px4_sitl_default`` leaves them in ``build/px4_sitl_default``) and ``LQGO_ARDUCOPTER`` (ArduCopter's
SITL binary, ``./waf configure --board sitl && ./waf copter``; its default parameters, ArduPilot's
``Tools/autotest/default_params/copter.parm``, as ``copter-*.parm`` beside it or in
``LQGO_ARDUCOPTER_PARAMS``); a test that needs one skips, saying so, when it is not set. Each
instance runs in a temporary working folder of its own (PX4's with the ``px4-*`` command links its
start-up script calls, one per module alias, as PX4's build makes them).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim_vehicle.firmware.px4 import command_links

PX4_ENV = "LQGO_PX4"
ARDUCOPTER_ENV, ARDUCOPTER_PARAMS_ENV = "LQGO_ARDUCOPTER", "LQGO_ARDUCOPTER_PARAMS"
OFFBOARD_BASE_PORT = 14540  # PX4 sends its onboard link to 14540 + instance (udpin there)
ARDUPILOT_BASE_PORT = 5760  # ArduCopter's SERIAL0 (MAVLink on TCP) at 5760 + 10 instance


def px4_folder() -> Path:
    """The PX4 SITL folder ``LQGO_PX4`` names, or skip the test saying what it needs."""
    folder = os.environ.get(PX4_ENV)
    if not folder or not (Path(folder) / "bin" / "px4").exists():
        pytest.skip(f"set {PX4_ENV} to a PX4 v1.17 SITL folder (bin/px4, etc/) to fly the real PX4 firmware")
    return Path(folder)


def arducopter_binary() -> tuple[Path, Path]:
    """ArduCopter's SITL binary and default parameters, or skip the test saying what it needs."""
    binary = os.environ.get(ARDUCOPTER_ENV)
    if not binary or not Path(binary).exists():
        pytest.skip(f"set {ARDUCOPTER_ENV} to an ArduCopter SITL binary to fly the real ArduPilot firmware")
    params = os.environ.get(ARDUCOPTER_PARAMS_ENV) or next(
        iter(sorted(Path(binary).parent.glob("copter*.parm"))), None
    )
    if params is None:
        pytest.skip(f"set {ARDUCOPTER_PARAMS_ENV} to ArduPilot's copter.parm (Tools/autotest/default_params)")
    return Path(binary), Path(params)


@contextlib.contextmanager
def _running(command: list[str], work: Path, env: dict[str, str] | None = None) -> Iterator[Path]:
    """``command`` in ``work`` (its own process group) for the length of the block: its log's path;
    stopped (TERM, then KILL) and ``work`` removed after."""
    log = work / "firmware.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            command,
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


@contextlib.contextmanager
def arducopter_quad(instance: int = 0) -> Iterator[Path]:
    """ArduCopter with its own quad model (``--model quad``, real time) as instance ``instance``
    (MAVLink on tcp:127.0.0.1:5760 + 10 instance), for the length of the block: the log's path."""
    binary, params = arducopter_binary()
    work = Path(tempfile.mkdtemp(prefix="lqgo-arducopter-"))
    command = [str(binary), "--model", "quad", "--speedup", "1", "--defaults", str(params), f"-I{instance}"]
    with _running(command, work) as log:
        yield log


@contextlib.contextmanager
def px4_sih(instance: int = 0) -> Iterator[Path]:
    """PX4 with its SIH quadrotor (airframe 10040_sihsim_quadx) as instance ``instance`` (its
    onboard link: udpin:0.0.0.0:14540 + instance), for the length of the block: the log's path."""
    folder = px4_folder()
    work = Path(tempfile.mkdtemp(prefix="lqgo-px4-"))
    bin_dir = command_links(folder, work)
    env = {**os.environ, "PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim"}
    env["PATH"] = f"{bin_dir}:{env.get('PATH', '')}"
    command = [str(bin_dir / "px4"), "-d", "-i", str(instance), "-w", str(work), str(folder / "etc")]
    with _running(command, work, env) as log:
        yield log
