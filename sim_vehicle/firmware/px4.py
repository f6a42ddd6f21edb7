"""The real PX4 in the loop: PX4 SITL (a ``make px4_sitl_default`` folder) flying the project's physics.

PX4 runs from its folder (``bin/px4`` and ``etc/``) in a working directory of its own, with its
airframe 10016_none_iris (``PX4_SIM_MODEL=none_iris``, ``PX4_SIMULATOR`` unset), so its start-up
script starts ``simulator_mavlink``, which connects to :class:`~sim_vehicle.firmware.hil.HilBridge`
on TCP 4560 + instance: PX4's own EKF2, rate controller, control allocation, commander and
failsafes fly rotorpy's vehicle, lock-step. Its ports, by instance N (0-9; PX4's own layout,
``px4-rc.mavlink``):

    TCP 4560 + N    its simulator (the bridge listens)
    UDP 14540 + N   its offboard link (PX4 sends from 14580 + N): the companion, ``udpin:``
    UDP 14280 + N   its onboard-payload link (answers to 14030 + N): the camera's LANDING_TARGET
                    (system 1, component 100), forwarded by PX4 to the offboard link
    UDP 18570 + N   its ground-station link (to 14550)

What the start-up differs in from PX4's own: the vehicle is system 1 whatever its instance (PX4
makes instance N system N + 1; the companion and its camera are system 1): the working directory
holds PX4's ``rcS`` with that one line changed (:data:`SYSTEM_ID_LINE`), run with ``px4 -s``; the
parameters the bridge's vehicle needs (its rotors, hover thrust) come in through PX4's own
``PX4_PARAM_<NAME>`` environment variables. The ``bin/px4-*`` command links the start-up script
calls are made in the working directory (a folder may carry them as plain stubs).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import shutil
import signal
import socket
import subprocess
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping

from companion.models.quadrotor import QuadrotorParams
from mission.world import World
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.firmware.arducopter import (
    STOP_TIMEOUT_S,
    ArduCopterProcess,
    BridgeLoop,
    FirmwareNotFound,
    _port_free,
    firmware_physics,
)
from sim_vehicle.firmware.hil import DEFAULT_HOME, HilBridge, HilConfig, home_field_enu_gauss
from sim_vehicle.physics.rotorpy_backend import RotorpySim

ENV_FOLDER = "LQGO_PX4"
AIRFRAME_MODEL = "none_iris"  # 10016_none_iris: a quad whose simulator is simulator_mavlink
STARTUP_SCRIPT = "lqgo-rcS"
SYSTEM_ID_LINE = "param set MAV_SYS_ID $((px4_instance+1))"
SIMULATOR_BASE_PORT = 4560  # TCP
OFFBOARD_BASE_PORT = 14540  # UDP, the companion's (PX4 sends from 14580 + N)
PAYLOAD_BASE_PORT = 14280  # UDP, PX4's onboard-payload link
PAYLOAD_REMOTE_BASE_PORT = 14030  # UDP, where that link answers: the camera binds it
COMPANION_UDP_BASE_PORTS = (OFFBOARD_BASE_PORT, PAYLOAD_BASE_PORT, PAYLOAD_REMOTE_BASE_PORT)
OTHER_UDP_BASE_PORTS = (14580, 18570, 13030, 13280)  # offboard local, GCS, gimbal: PX4 binds them too
MAX_INSTANCE = 9  # from 10, PX4 sends every instance's offboard link to 14549
DEFAULT_PHYSICS_RATE_HZ = 300.0  # one HIL_SENSOR per step (PX4's simulators: 250 Hz)
LOCK_FILE = "/tmp/px4_lock-{}"  # PX4 holds it (flock) while instance N runs on this machine


@dataclass(frozen=True)
class Px4Files:
    """A PX4 SITL folder: its binary, its command aliases and its ROMFS (``etc/``)."""

    folder: Path

    @property
    def binary(self) -> Path:
        return self.folder / "bin" / "px4"

    @property
    def etc(self) -> Path:
        return self.folder / "etc"


def is_px4_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder (PX4's); a file is ArduCopter's binary."""
    return Path(path).expanduser().is_dir()


def locate_px4(folder: str | None = None, environ: Mapping[str, str] | None = None) -> Px4Files:
    """PX4's folder: ``folder`` or $LQGO_PX4, with ``bin/px4``, ``bin/px4-alias.sh`` and
    ``etc/init.d-posix/rcS``; FirmwareNotFound says what is missing."""
    env = os.environ if environ is None else environ
    named = folder or env.get(ENV_FOLDER)
    if not named:
        raise FirmwareNotFound(
            f"no PX4 SITL folder: pass --firmware FOLDER or set {ENV_FOLDER} (PX4-Autopilot's "
            "make px4_sitl_default leaves it in build/px4_sitl_default)"
        )
    files = Px4Files(Path(named).expanduser().resolve())
    needed = (files.binary, files.folder / "bin" / "px4-alias.sh", files.etc / "init.d-posix" / "rcS")
    missing = [str(p.relative_to(files.folder)) for p in needed if not p.is_file()]
    if missing:
        raise FirmwareNotFound(f"{files.folder}: not a PX4 SITL folder (no {', '.join(missing)})")
    if not os.access(files.binary, os.X_OK):
        raise FirmwareNotFound(f"{files.binary}: not executable")
    return files


@dataclass(frozen=True)
class Px4Config:
    """How PX4 runs: which, which instance (its ports), how fast, where, what else set."""

    files: Px4Files
    instance: int = 0
    physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ  # one physics step per HIL_SENSOR
    work_dir: Path | None = None  # kept; None: a temporary directory, removed at the end
    parameters: tuple[tuple[str, float], ...] = ()  # more, after the bridge's
    host: str = "127.0.0.1"
    home: tuple[float, float, float] = DEFAULT_HOME  # the physics' origin: lat, lon, alt (m AMSL)

    def port(self, base: int) -> int:
        return base + self.instance

    @property
    def mavlink_port(self) -> int:
        return self.port(OFFBOARD_BASE_PORT)

    @property
    def mavlink_url(self) -> str:
        """Where the companion listens: PX4's offboard link, as on a real vehicle's companion."""
        return f"udpin:0.0.0.0:{self.mavlink_port}"


def free_px4_instance(first: int = 0, last: int = MAX_INSTANCE, host: str = "127.0.0.1") -> int:
    """The first PX4 instance from ``first`` not running on this machine (its lock free) whose
    ports, the companion's among them, are all free now."""
    for instance in range(first, last + 1):
        udp = [base + instance for base in (*COMPANION_UDP_BASE_PORTS, *OTHER_UDP_BASE_PORTS)]
        if (
            _lock_free(instance)
            and _port_free(host, SIMULATOR_BASE_PORT + instance, socket.SOCK_STREAM)
            and all(_port_free(host, p, socket.SOCK_DGRAM) for p in udp)
        ):
            return instance
    raise RuntimeError(f"no free PX4 instance between {first} and {last}")


def _lock_free(instance: int) -> bool:
    """Whether no PX4 holds instance ``instance``'s lock file."""
    path = Path(LOCK_FILE.format(instance))
    if not path.exists():
        return True
    try:
        with path.open("rb") as f:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(f, fcntl.LOCK_UN)
    except OSError:
        return False
    return True


def px4_physics(
    params: QuadrotorParams,
    world: World,
    config: PhysicsConfig,
    physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ,
) -> RotorpySim:
    """rotorpy's vehicle for PX4 (:func:`~sim_vehicle.firmware.arducopter.firmware_physics`), its
    magnetometer reading the site's field (PX4's EKF2 checks it against its world magnetic model)."""
    return firmware_physics(replace(params, k_d_gauss=home_field_enu_gauss()), world, config, physics_rate_hz)


def command_links(folder: Path, work: Path) -> Path:
    """``work/bin`` with the px4 binary, px4-alias.sh and a px4-<module> link for every alias in it
    (what PX4's build makes; its start-up script calls them from PATH)."""
    bin_dir = work / "bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    for name in ("px4", "px4-alias.sh"):
        shutil.copy2(folder / "bin" / name, bin_dir / name)
    aliases = (folder / "bin" / "px4-alias.sh").read_text()
    for module in re.findall(r"^alias (\w+)=", aliases, flags=re.MULTILINE):
        link = bin_dir / f"px4-{module}"
        if not link.is_symlink():
            link.symlink_to("px4")
    return bin_dir


def startup_script(files: Px4Files, work: Path) -> Path:
    """PX4's rcS with the vehicle made system 1 whatever its instance, in ``work``."""
    text = (files.etc / "init.d-posix" / "rcS").read_text()
    if text.count(SYSTEM_ID_LINE) != 1:
        raise FirmwareNotFound(f"{files.etc}/init.d-posix/rcS: no '{SYSTEM_ID_LINE}' (not PX4 v1.17's)")
    path = work / STARTUP_SCRIPT
    path.write_text(text.replace(SYSTEM_ID_LINE, "param set MAV_SYS_ID 1  # lqgo: system 1 at any instance"))
    return path


class Px4Process(ArduCopterProcess):
    """PX4 as a child process (its own process group: its start-up script's shells too)."""

    TEMPORARY_PREFIX = "lqgo-px4-"

    def command(self) -> list[str]:
        c = self.config
        return [
            str(self.work_dir / "bin" / "px4"),
            "-d",
            "-i",
            str(c.instance),
            "-w",
            str(self.work_dir),
            "-s",
            str(self.work_dir / STARTUP_SCRIPT),
            str(c.files.etc),
        ]

    def environment(self, parameters: Mapping[str, float]) -> dict[str, str]:
        """PX4's start-up environment: the airframe, no other simulator, the parameters."""
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PX4_", "px4_"))}
        bin_dir = self.work_dir / "bin"
        env.update(PX4_SIM_MODEL=AIRFRAME_MODEL, PATH=f"{bin_dir}:{env.get('PATH', '')}")
        for name, value in {**parameters, **dict(self.config.parameters)}.items():
            env[f"PX4_PARAM_{name}"] = f"{value:g}"
        return env

    def start(self, parameters: Mapping[str, float]) -> None:
        self.work_dir.mkdir(parents=True, exist_ok=True)
        command_links(self.config.files.folder, self.work_dir)
        startup_script(self.config.files, self.work_dir)
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                self.command(),
                cwd=self.work_dir,
                env=self.environment(parameters),
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
            )

    def terminate(self) -> None:
        if self.alive():
            assert self.proc is not None
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)

    def stop(self) -> int | None:
        """SIGTERM to its process group, then SIGKILL after a few seconds; remove a temporary
        working directory."""
        if self.proc is not None and self.proc.poll() is None:
            self.terminate()
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        return super().stop()


class Px4Loop(BridgeLoop):
    """PX4 and the HIL bridge behind it: ``with Px4Loop(sim, config) as loop:``."""

    def __init__(
        self,
        sim: RotorpySim,
        config: Px4Config,
        truth_port: int | None = None,
        duration_s: float | None = None,
    ) -> None:
        hil = HilConfig(
            host=config.host,
            simulator_port=config.port(SIMULATOR_BASE_PORT),
            payload_port=config.port(PAYLOAD_BASE_PORT),
            payload_local_port=config.port(PAYLOAD_REMOTE_BASE_PORT),
            truth_port=truth_port,
            duration_s=duration_s,
            home=config.home,
        )
        super().__init__(config, HilBridge(sim, hil), Px4Process(config))

    def firmware_parameters(self) -> dict[str, float]:
        return self.bridge.firmware_parameters()
