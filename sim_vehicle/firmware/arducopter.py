"""ArduCopter SITL in the loop: the real firmware flying the project's physics, lock-step.

:class:`FirmwareLoop` is the whole of it: it binds the physics bridge
(:class:`~sim_vehicle.firmware.bridge.FirmwareBridge`) on UDP 9002 + 10 * I, starts the firmware
(:class:`ArduCopterProcess`) in a temporary working directory of its own (it writes eeprom.bin and
logs/ there) as

    arducopter --model JSON:127.0.0.1 --speedup 1 --defaults lqgo-defaults.parm,lqgo-bridge.parm -I I
               --serial0 tcp:0 --home -35.363262,149.165237,0,0

and answers its servo frames on a thread until stopped. ``lqgo-defaults.parm`` is a copy of the
stock defaults (PARM), ``lqgo-bridge.parm`` what the physics says the vehicle is (frame, motor
output model, hover thrust, physics rate: ``FirmwareBridge.firmware_parameters``), after them so
it has the last word; both lie in the working directory and are named relative to it, because the
firmware splits ``--defaults`` at every comma (a run folder named for its wind, ``...-wind1,0,0``,
made it look for half a path and panic); ``--serial0 tcp:0`` makes SERIAL0 (the companion's port,
TCP 5760 + 10 * I) not wait for a client, so the firmware boots (and its EKF converges) before the
companion connects. Home is the physics' origin (world ENU (0, 0, 0) = NED (0, 0, 0)), at sea
level (:data:`DEFAULT_HOME`).

Ports of instance I: the companion's MAVLink ``tcp:127.0.0.1:5760+10*I`` (SERIAL0), the camera's
``5762+10*I`` (SERIAL1), the physics ``udp 9002+10*I``; the firmware also binds UDP 5501 + 10 * I
(RC in) and 9005 + 10 * I (IRLock): :func:`free_instance` finds an I with all of them free.

Where the firmware is: ``LQGO_ARDUCOPTER`` names the binary (any ArduCopter SITL build: ``./waf
configure --board sitl && ./waf copter`` gives ``build/sitl/bin/arducopter``) and
``LQGO_ARDUCOPTER_PARAMS`` its default parameters (ArduPilot's
``Tools/autotest/default_params/copter.parm``); without the latter, the one ``copter*.parm``
beside the binary (:func:`locate_firmware`).
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping

from companion.models.airframe import load_airframe
from companion.models.quadrotor import QuadrotorParams
from mission.world import World
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.firmware.bridge import BridgeConfig, BridgeSummary, FirmwareBridge
from sim_vehicle.physics import rotorpy_vehicle
from sim_vehicle.physics.rotorpy_backend import RotorpySim, default_vehicle

ENV_BINARY = "LQGO_ARDUCOPTER"
ENV_PARAMS = "LQGO_ARDUCOPTER_PARAMS"
BRIDGE_PARM = "lqgo-bridge.parm"
DEFAULTS_PARM = "lqgo-defaults.parm"  # the stock defaults' copy in the working directory
FIRMWARE_LOG = "firmware.log"
MAVLINK_BASE_PORT = 5760  # SERIAL0, TCP
SERIAL1_BASE_PORT = 5762  # SERIAL1, TCP
JSON_BASE_PORT = 9002  # the physics, UDP
OTHER_UDP_BASE_PORTS = (5501, 9005)  # RC input, IRLock: bound by the firmware too
PORT_STRIDE = 10  # ports of instance I: base + 10 * I
DEFAULT_PHYSICS_RATE_HZ = 1200.0  # ArduPilot's SIM_RATE_HZ default for copters
# The firmware's home (lat deg, lon deg, alt m AMSL, heading deg): ArduPilot's SITL default place
# (CMAC), at sea level: rotorpy's thrust knows no air density, and at CMAC's 584 m the firmware's
# air-density compensation would raise every thrust setpoint by ~6 % (hover 0.47 instead of 0.50)
DEFAULT_HOME = (-35.363262, 149.165237, 0.0, 0.0)
# The earth field's declination there (degrees east of true north), as the firmware's own world
# magnetic model simulates its compass: measured, the field at DEFAULT_HOME read by the resting
# vehicle facing east, atan2(east, north) = atan2(0.0527, 0.2322) G. Set as COMPASS_DEC (with
# COMPASS_AUTODEC 0), as a lab without GPS sets its site's: else the firmware's heading is the
# magnetic one (12.8 deg off) until its simulated GPS is found (~9 s after boot), then swings by
# 17 deg over 10 s and is still 2-4 deg off a minute later (measured on 4.6.2)
DEFAULT_HOME_DECLINATION_DEG = 12.797
STOP_TIMEOUT_S = 5.0


class FirmwareNotFound(RuntimeError):
    """No firmware binary or parameter file where the flags or the environment point."""


@dataclass(frozen=True)
class FirmwareFiles:
    """An ArduCopter SITL binary and its default parameter file."""

    binary: Path
    defaults: Path


def locate_firmware(
    binary: str | None = None, defaults: str | None = None, environ: Mapping[str, str] | None = None
) -> FirmwareFiles:
    """The firmware: ``binary`` or $LQGO_ARDUCOPTER; its parameters: ``defaults``, or
    $LQGO_ARDUCOPTER_PARAMS, or the one ``copter*.parm`` beside the binary. FirmwareNotFound says
    what is missing."""
    env = os.environ if environ is None else environ
    named = binary or env.get(ENV_BINARY)
    if not named:
        raise FirmwareNotFound(
            f"no ArduCopter SITL binary: pass --firmware FILE or set {ENV_BINARY} "
            "(build one with ./waf configure --board sitl && ./waf copter)"
        )
    path = Path(named).expanduser()
    if not path.is_file() or not os.access(path, os.X_OK):
        raise FirmwareNotFound(f"{path}: not an executable file (the ArduCopter SITL binary)")
    return FirmwareFiles(path.resolve(), _defaults_for(path, defaults or env.get(ENV_PARAMS)))


def _defaults_for(binary: Path, named: str | None) -> Path:
    if named:
        path = Path(named).expanduser()
        if not path.is_file():
            raise FirmwareNotFound(f"{path}: no such parameter file")
        return path.resolve()
    found = sorted(binary.parent.glob("copter*.parm"))
    if len(found) != 1:
        what = "none" if not found else ", ".join(p.name for p in found)
        raise FirmwareNotFound(
            f"the firmware's default parameters: set {ENV_PARAMS} or --firmware-params (ArduPilot's "
            f"Tools/autotest/default_params/copter.parm); copter*.parm beside {binary.name}: {what}"
        )
    return found[0].resolve()


@dataclass(frozen=True)
class FirmwareConfig:
    """How the firmware runs: which, which instance (its ports), how fast, where, what else set."""

    files: FirmwareFiles
    instance: int = 0
    speedup: float = 1.0  # --speedup: 1 is real time (the physics may be slower; then so is it)
    physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ  # one physics step per servo frame
    work_dir: Path | None = None  # kept; None: a temporary directory, removed at the end
    parameters: tuple[tuple[str, float], ...] = ()  # more defaults, after the bridge's
    host: str = "127.0.0.1"
    home: tuple[float, float, float, float] = DEFAULT_HOME  # the physics' origin: lat, lon, alt (m), heading
    # the site's declination (deg east) the firmware is told (COMPASS_DEC, COMPASS_AUTODEC 0); None:
    # its own, from its world magnetic model once its GPS has a fix. Another home needs its own value
    declination_deg: float | None = DEFAULT_HOME_DECLINATION_DEG

    def site_parameters(self) -> dict[str, float]:
        """What the site sets in the firmware: its declination (``declination_deg``), if given."""
        if self.declination_deg is None:
            return {}
        return {"COMPASS_DEC": round(math.radians(self.declination_deg), 5), "COMPASS_AUTODEC": 0}

    def port(self, base: int) -> int:
        return base + PORT_STRIDE * self.instance

    @property
    def mavlink_port(self) -> int:
        return self.port(MAVLINK_BASE_PORT)

    @property
    def mavlink_url(self) -> str:
        """Where the companion connects (SERIAL0), as MAVProxy and the companion name links."""
        return f"tcp:{self.host}:{self.mavlink_port}"


def free_instance(first: int = 1, last: int = 99, host: str = "127.0.0.1") -> int:
    """The first instance number from ``first`` whose TCP and UDP ports are all free now."""
    for instance in range(first, last + 1):
        tcp = [
            base + PORT_STRIDE * instance
            for base in (MAVLINK_BASE_PORT, SERIAL1_BASE_PORT, SERIAL1_BASE_PORT + 1)
        ]
        udp = [base + PORT_STRIDE * instance for base in (JSON_BASE_PORT, *OTHER_UDP_BASE_PORTS)]
        if all(_port_free(host, p, socket.SOCK_STREAM) for p in tcp) and all(
            _port_free(host, p, socket.SOCK_DGRAM) for p in udp
        ):
            return instance
    raise RuntimeError(f"no free firmware instance between {first} and {last}")


def _port_free(host: str, port: int, kind: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def firmware_physics(
    params: QuadrotorParams,
    world: World,
    config: PhysicsConfig,
    physics_rate_hz: float = DEFAULT_PHYSICS_RATE_HZ,
) -> RotorpySim:
    """rotorpy's vehicle of ``config.airframe`` with one sub-step per firmware frame: the physics
    rate must be a whole number of sub-steps per camera period and per IMU period."""
    substeps = physics_rate_hz / params.camera_rate_hz
    if not (_whole(substeps) and _whole(physics_rate_hz / params.imu_rate_hz)):
        raise ValueError(
            f"the physics rate ({physics_rate_hz:g} Hz) must be a multiple of the camera "
            f"({params.camera_rate_hz:g} Hz) and IMU ({params.imu_rate_hz:g} Hz) rates"
        )
    config = replace(config, backend="rotorpy", substeps_per_period=int(round(substeps)))
    return RotorpySim(params, world, config, vehicle=firmware_vehicle(params, config.airframe))


def _whole(x: float) -> bool:
    return round(x) >= 1 and abs(x - round(x)) < 1e-9


def firmware_vehicle(params: QuadrotorParams, airframe: str) -> dict[str, Any]:
    """rotorpy's vehicle of ``airframe`` (its [rotorpy] section, else the Hummingbird) with motors
    sized for the firmware: full thrust (MOT_SPIN_MAX) is the airframe's ``max_thrust_n``, what
    normalized thrust 1.0 means to the companion, i.e. ``rotor_speed_max = sqrt(max_thrust_n / (4
    k_eta))`` (663 rad/s for 9.8 N on the Hummingbird: thrust-to-weight 2, hover at 0.5), unless
    the [rotorpy] section sets ``rotor_speed_max`` itself. rotorpy's own 1500 rad/s would give the
    Hummingbird a thrust-to-weight of 10, hover at 0.1 and five times the control authority
    ArduCopter's default rate gains are tuned for: it oscillates at ~10 Hz."""
    vehicle = rotorpy_vehicle(airframe) or default_vehicle(params)
    section = load_airframe(airframe).rotorpy
    if section is None or "rotor_speed_max" not in dict(section.overrides):
        vehicle["rotor_speed_max"] = math.sqrt(params.max_thrust_n / (4.0 * float(vehicle["k_eta"])))
    return vehicle


class ArduCopterProcess:
    """The firmware as a child process in a working directory of its own."""

    TEMPORARY_PREFIX = "lqgo-arducopter-"

    def __init__(self, config: Any) -> None:
        self.config = config
        self._temporary = config.work_dir is None
        self.work_dir = (
            Path(tempfile.mkdtemp(prefix=self.TEMPORARY_PREFIX))
            if self._temporary
            else Path(config.work_dir).expanduser().resolve()
        )
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def log_path(self) -> Path:
        """The firmware's console output (in the working directory; gone with a temporary one)."""
        return self.work_dir / FIRMWARE_LOG

    def command(self) -> list[str]:
        c = self.config
        return [
            str(c.files.binary),
            "--model",
            f"JSON:{c.host}",
            "--speedup",
            f"{c.speedup:g}",
            "--defaults",
            f"{DEFAULTS_PARM},{BRIDGE_PARM}",  # in its working directory: no path (it splits at commas)
            "-I",
            str(c.instance),
            "--serial0",
            "tcp:0",
            "--home",
            ",".join(f"{v:.7f}".rstrip("0").rstrip(".") for v in c.home),
        ]

    def start(self, parameters: Mapping[str, float]) -> None:
        """Copy the stock defaults, write the bridge's parameters (then the config's own) and start
        the binary."""
        self.work_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(self.config.files.defaults, self.work_dir / DEFAULTS_PARM)
        lines = [
            f"{name} {value:g}" for name, value in {**parameters, **dict(self.config.parameters)}.items()
        ]
        (self.work_dir / BRIDGE_PARM).write_text(
            "# written by lqgo's firmware bridge\n" + "\n".join(lines) + "\n"
        )
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                self.command(),
                cwd=self.work_dir,
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def terminate(self) -> None:
        """Ask the firmware to exit (SIGTERM). It exits only while its physics answers: blocked on a
        missing answer it never looks, so stop it before the bridge."""
        if self.alive():
            assert self.proc is not None
            self.proc.send_signal(signal.SIGTERM)

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL after a few seconds; remove a temporary working directory."""
        code = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.terminate()
                try:
                    self.proc.wait(STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
            code = self.proc.returncode
        if self._temporary:
            shutil.rmtree(self.work_dir, ignore_errors=True)
        return code

    def log_tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class BridgeLoop(ABC):
    """A firmware process and the bridge behind it, as one unit: start, fly, stop (whichever
    firmware: :class:`FirmwareLoop` is ArduCopter's, :class:`~sim_vehicle.firmware.px4.Px4Loop` PX4's).

    ``with loop:`` boots the firmware against the bridge's physics; the companion (or a test)
    connects to ``loop.mavlink_url``; leaving the block stops both, and ``loop.summary`` is then the
    run's :class:`BridgeSummary` (``loop.bridge.truth`` the true path; :meth:`stop` stops earlier
    and returns the same).
    """

    def __init__(self, config: Any, bridge: Any, process: Any) -> None:
        self.config = config
        self.bridge = bridge
        self.process = process
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._summary: BridgeSummary | None = None  # the bridge thread's
        self.summary: BridgeSummary | None = None  # the run's, once stopped

    @property
    def mavlink_url(self) -> str:
        return self.config.mavlink_url

    @abstractmethod
    def firmware_parameters(self) -> dict[str, float]:
        """What the firmware is told at its start (the bridge's vehicle, the site)."""

    def start(self) -> BridgeLoop:
        """Start the firmware and the bridge's thread (OSError, all closed again, if the binary won't run)."""
        try:
            self.process.start(self.firmware_parameters())
        except BaseException:
            self.bridge.close()
            self.process.stop()
            raise
        self._thread = threading.Thread(target=self._run, name="firmware-bridge", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        self._summary = self.bridge.run(self._stop, self.process.alive)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the bridge stops on its own (its duration, or the firmware exited)."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self) -> BridgeSummary:
        """Stop the firmware (the bridge answers it until it has exited), then the bridge; clean up.
        Once stopped, the same summary again (``summary`` holds it too)."""
        if self.summary is not None:
            return self.summary
        self.bridge.stopping = True
        self.process.terminate()
        if self._thread is not None:
            self._thread.join(STOP_TIMEOUT_S)
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.summary = self._summary or self.bridge.summary()
        self.bridge.close()
        self.process.stop()
        return self.summary

    def __enter__(self) -> BridgeLoop:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class FirmwareLoop(BridgeLoop):
    """ArduCopter and the JSON bridge behind it: ``with FirmwareLoop(sim, config) as loop:``."""

    def __init__(
        self,
        sim: RotorpySim,
        config: FirmwareConfig,
        truth_port: int | None = None,
        duration_s: float | None = None,
    ) -> None:
        bridge_config = BridgeConfig(
            host=config.host,
            json_port=config.port(JSON_BASE_PORT),
            serial1_port=config.port(SERIAL1_BASE_PORT),
            truth_port=truth_port,
            duration_s=duration_s,
        )
        super().__init__(config, FirmwareBridge(sim, bridge_config), ArduCopterProcess(config))

    def firmware_parameters(self) -> dict[str, float]:
        return {**self.bridge.firmware_parameters(), **self.config.site_parameters()}
