"""`lqgo fly NAME`: the end-to-end demo, as a user would run it by hand.

Starts ``lqgo sim`` and ``lqgo companion`` as separate processes on free loopback ports,
records the simulator's ground truth like a ground station would (LOCAL_POSITION_NED and WIND_COV
from the truth component, never seen by the companion), uploads the mission over Zenoh, shows
progress, stops both at the goal, and summarizes the flight with figures like the paper's Figs. 1,
7, 8, and with the companion's wind estimate (``--estimate-wind``) against the true wind.
"""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.daemon import Phase
from companion.flight.verdict import depth_from_clearance, verdict_of
from companion.jsonsafe import dumps
from companion.mavlink.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID, TRUTH_COMPONENT_ID
from companion.mavlink.signing import SigningMAVLink, SigningState, load_key_file
from companion.models.airframe import DEFAULT_AIRFRAME, Airframe, load_airframe
from companion.tools.plots import flight_figures, wind_figure
from companion.tools.rehearsal import SlowCore
from mission.examples import resolve_mission
from mission.schema import Mission
from mission.view import FlightView
from mission.zenoh_config import ZenohSettings
from mission.zenoh_io import (
    open_session,
    subscribe_events,
    subscribe_telemetry,
    upload_mission,
)
from sim_vehicle.config import PhysicsConfig, WindConfig, run_conditions


@dataclass(frozen=True)
class HarnessConfig:
    """One end-to-end flight: the simulator and the companion as processes (``lqgo fly``).

    ``physics`` is the simulator's backend; the simulator and the companion read the same
    ``airframe`` (a shipped name or a TOML file); ``wind`` blows on the simulated vehicle only, which
    starts facing ``yaw_deg``.
    """

    noise_scale: float | None = None  # None: the mission's
    seed: int = 0
    lockstep: bool = True
    timeout_s: float = 180.0  # wall clock
    hover_after_goal_s: float = 1.0  # vehicle time hovering at the goal before stopping
    out_dir: Path = Path("runs")
    constraint: str = "halfspace"
    quiet: bool = False
    signing_key: Path | None = None  # key file: the simulator and the companion sign and verify MAVLink 2
    sim_args: tuple[str, ...] = ()  # extra `lqgo sim` options (fault tests: --loss-timeout, ...)
    companion_args: tuple[str, ...] = ()  # extra `lqgo companion` options (--camera-timeout, ...)
    physics: str = PhysicsConfig().backend
    airframe: str = DEFAULT_AIRFRAME
    wind: WindConfig = field(default_factory=WindConfig)
    yaw_deg: float = 0.0  # the simulated vehicle's start heading (degrees counter-clockwise from east)
    # > 1: rehearse a slow companion (companion.tools.rehearsal): its process gets 1/slow_core of one
    # core, by slow_core_by ("load": busy competitors, "quota": a CPU quota); the simulator and this
    # process stay off that core
    slow_core: int = 1
    slow_core_by: str = "load"
    autopilot: str = "px4"  # the simulator's personality; the companion is told to expect it
    estimate: str = "camera"  # what the companion flies on (companion.mavlink.measurements.ESTIMATES)
    # the vehicle's own estimate's unreported error (world ENU, m): what a lying estimator costs
    estimate_bias_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    record: bool = True  # the flight's Rerun recording, run_dir/flight.rrd (mission.view)
    live_view: bool = False  # stream it to a Rerun viewer spawned for the flight as well
    # the real firmware in front of the physics (`lqgo sim --firmware`): ArduCopter SITL's binary
    # ("" for $LQGO_ARDUCOPTER) or a PX4 SITL folder; None: the project's simulator. It flies
    # rotorpy's multirotor (``physics`` and ``autopilot`` are then rotorpy and ardupilot or px4); the
    # companion connects to its own MAVLink port (docs/sim_vehicle.md, "The real firmware in the loop")
    firmware: str | None = None
    firmware_connect_timeout_s: float = 60.0  # wall: the companion's wait for the firmware's streams


FIRMWARE_PHYSICS, FIRMWARE_AUTOPILOT = "rotorpy", "ardupilot"  # what a firmware flight flies
PX4_AUTOPILOT = "px4"  # ...when the firmware is a PX4 folder
# Vehicle time (s after boot) from which the firmware's attitude can be the companion's heading
# reference (its estimate starts from ATTITUDE's yaw, and its field calibration from ATTITUDE):
# measured on ArduCopter 4.6.2, DCM reports from 2 s, EKF3 takes over at 3.9 s reporting yaw 0 until it
# has aligned its yaw at 5.4 s. The harness starts the companion after this (arming waits ~24 s anyway)
FIRMWARE_ATTITUDE_READY_S = 8.0
FIRMWARE_BOOT_WAIT_S = 60.0  # wall: the most the harness waits for that much vehicle time


class HarnessError(ValueError):
    """A flight the harness cannot set up as configured (before any process starts)."""


def flown_config(config: HarnessConfig) -> HarnessConfig:
    """``config`` as it will be flown: with the firmware, rotorpy's physics, ArduPilot, lock-step (the
    firmware and its physics always are). HarnessError for what the firmware cannot do: signing (its
    signing is its own, set up in its parameters)."""
    if config.firmware is None:
        return config
    if config.signing_key is not None:
        raise HarnessError("--signing-key: the firmware signs by its own parameters, not lqgo's key")
    autopilot = PX4_AUTOPILOT if _is_px4(config.firmware) else FIRMWARE_AUTOPILOT
    return replace(config, physics=FIRMWARE_PHYSICS, autopilot=autopilot, lockstep=True)


def _is_px4(firmware: str) -> bool:
    """A folder is PX4's SITL build; a file (or "", $LQGO_ARDUCOPTER) ArduCopter's binary."""
    return bool(firmware) and Path(firmware).expanduser().is_dir()


@dataclass
class TruthRecorder:
    """A ground-station-style listener: the simulator's truth stream over MAVLink/UDP. With a
    signing ``key`` it signs its HEARTBEATs (a signed vehicle streams only to verified peers) and
    verifies what it reads."""

    address: tuple[str, int]
    key: bytes | None = None
    times_s: list[float] = field(default_factory=list)
    positions_m: list[list[float]] = field(default_factory=list)
    wind_times_s: list[float] = field(default_factory=list)
    winds_enu_mps: list[list[float]] = field(default_factory=list)  # the true wind at the vehicle
    collisions: int = 0
    # called with (vehicle time s, position m, world frame) for each truth sample, on its thread
    on_position: Callable[[float, list[float]], None] | None = None
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="truth", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def write_csv(self, path: Path) -> None:
        """The recorded truth: time_s, x, y, z (paper frame, m)."""
        rows = [f"{t:.4f},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f}" for t, p in zip(self.times_s, self.positions_m)]
        path.write_text("time_s,x_m,y_m,z_m\n" + "\n".join(rows) + "\n")

    def wind_series(self) -> tuple[np.ndarray, np.ndarray]:
        """The true wind: (times_s (n,), winds_enu_mps (n, 3)) in time order."""
        times_s = np.array(self.wind_times_s)
        order = np.argsort(times_s, kind="stable")
        return times_s[order], np.array(self.winds_enu_mps).reshape(-1, 3)[order]

    def _run(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        signing = None if self.key is None else SigningState(self.key)
        mav = SigningMAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID, signing)
        mav.robust_parsing = True
        next_beat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_beat:  # the simulator streams to whoever spoke lately
                beat = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                sock.sendto(beat.pack(mav), self.address)
                next_beat = time.monotonic() + 1.0
            try:
                data = sock.recv(65536)
            except socket.timeout:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_srcComponent() != TRUTH_COMPONENT_ID:
                    continue
                if msg.get_type() == "LOCAL_POSITION_NED":
                    time_s, position_m = (
                        msg.time_boot_ms * 1e-3,
                        frames.ned_to_enu(np.array([msg.x, msg.y, msg.z])),
                    )
                    self.times_s.append(time_s)
                    self.positions_m.append(position_m.tolist())
                    if self.on_position is not None:
                        self._report_position(time_s, position_m)
                elif msg.get_type() == "WIND_COV":
                    self.wind_times_s.append(msg.time_usec * 1e-6)
                    wind_ned = np.array([msg.wind_x, msg.wind_y, msg.wind_z])
                    self.winds_enu_mps.append(frames.ned_to_enu(wind_ned).tolist())
                elif msg.get_type() == "NAMED_VALUE_INT":
                    self.collisions = max(self.collisions, int(msg.value))
        sock.close()

    def _report_position(self, time_s: float, position_m: np.ndarray) -> None:
        """Hand a sample to ``on_position``; one that raises is dropped for the rest of the flight
        (said once), and the truth goes on being recorded: the flight's score never depends on it."""
        try:
            self.on_position(time_s, position_m)
        except Exception as exc:
            print(
                f"truth: {self.on_position} failed ({type(exc).__name__}: {exc}); not called again",
                file=sys.stderr,
            )
            self.on_position = None


# Loopback ports a harness hands its children: below Linux's ephemeral range (32768-60999), where the
# kernel takes the source ports of outgoing connections, so none can take a port between its pick and
# the child's bind (one did, under two test workers: bind(0)'s ports are ephemeral ones)
HARNESS_PORTS = range(20000, 32768)


def free_port(kind: int, attempts: int = 200) -> int:
    """A loopback port of socket ``kind`` free now, at random in ``HARNESS_PORTS`` (picked and
    released: the child binds it)."""
    pick = random.SystemRandom()
    for _ in range(attempts):
        port = pick.choice(HARNESS_PORTS)
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise OSError(f"no free loopback port in {HARNESS_PORTS.start}-{HARNESS_PORTS.stop - 1}")


def lqgo_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "companion.cli", *args]


def start_process(cmd: list[str], log: Path) -> subprocess.Popen:
    handle = log.open("w")
    return subprocess.Popen(
        cmd,
        stdout=handle,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def stop_processes(*procs: subprocess.Popen, timeout_s: float = 10.0) -> list[int]:
    """SIGINT every process at once, then wait for each (killed after ``timeout_s``): the
    simulator is stopped together with its companion, so it never outlives it long enough to
    fly the offboard-loss failsafe (0.5 s of vehicle time) on the way out."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return [proc.returncode for proc in procs]


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


class Progress:
    """Telemetry and events from the companion, gathered on Zenoh threads."""

    def __init__(self) -> None:
        self.state: dict[str, Any] = {}
        self.events: list[dict[str, Any]] = []
        self.goal = threading.Event()
        self.landed = threading.Event()

    def on_state(self, state: dict[str, Any]) -> None:
        self.state = state

    def on_event(self, event: dict[str, Any]) -> None:
        self.events.append(event)
        if event.get("event") == "goal_reached":
            self.goal.set()
        if event.get("event") == "failsafe" and "vehicle in" in str(event.get("reason", "")):
            self.landed.set()

    def failsafes(self) -> int:
        """The companion's failsafe events heard so far."""
        return sum(e.get("event") == "failsafe" for e in self.events)

    def line(self) -> str:
        s = self.state
        if not s:
            return "waiting for the companion's telemetry..."
        pos = s.get("position_m") or [float("nan")] * 3
        prog, length = s.get("progress_m"), s.get("path_length_m")
        prog, length = (v if v is None else round(v, 2) for v in (prog, length))
        clear = s.get("clearance_m")
        return (
            f"t={s.get('time', 0):6.2f}s {str(s.get('phase')):9} {str(s.get('mode')):10} "
            f"pos=({pos[0]:5.2f},{pos[1]:5.2f},{pos[2]:5.2f}) path {prog}/{length} m "
            f"clear={'-' if clear is None else f'{clear:.2f}'} m "
            f"cycle={s.get('cycle_ms_median') or 0:.2f} ms"
        )


FLIGHT_PHASES = frozenset(p.value for p in (Phase.FLYING, Phase.AT_GOAL, Phase.HOLDING))


@dataclass
class WindEstimates:
    """The companion's wind estimate from its telemetry while it flies (``FLIGHT_PHASES``): vehicle
    time (s), wind (world ENU, m/s) and its standard deviations (m/s), one row per state sample."""

    rows: list[tuple[float, list[float], list[float]]] = field(default_factory=list)

    def on_state(self, state: dict[str, Any]) -> None:
        wind, sigma = state.get("wind_enu_mps"), state.get("wind_sigma_mps")
        if state.get("phase") in FLIGHT_PHASES and wind is not None and sigma is not None:
            self.rows.append((float(state["time"]), wind, sigma))  # one append: safe on Zenoh's thread

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times_s (n,), winds_enu_mps (n, 3), sigmas_mps (n, 3)); NaN for a component sent as null."""
        times_s = np.array([r[0] for r in self.rows], dtype=float)
        winds, sigmas = (np.array([r[k] for r in self.rows], dtype=float).reshape(-1, 3) for k in (1, 2))
        return times_s, winds, sigmas


class FlightHarness:
    """The simulator and the companion as separate processes, plus a Zenoh client and a truth
    recorder: what ``lqgo fly`` drives, and what the end-to-end tests drive step by step."""

    def __init__(
        self,
        mission: Mission,
        data: dict[str, Any],
        config: HarnessConfig,
        vehicle_proxy: Callable[[tuple[str, int]], int] | None = None,
    ):
        """``vehicle_proxy(vehicle_address) -> port``: the companion connects to that loopback port
        instead of the vehicle's (a fault-injecting relay in the tests). The mission flown (``data``)
        has the robot radius the airframe makes it (:meth:`Airframe.vehicle_radius_m`); a bad
        airframe raises :class:`~companion.models.airframe.AirframeError` here, before any process starts."""
        self.vehicle_proxy = vehicle_proxy
        config = flown_config(config)
        self.mission, self.config = mission, config
        # the firmware's binary and parameters, found now: a missing one fails before any process starts
        self.firmware_files = None if config.firmware is None else _firmware_files(config.firmware)
        self.airframe = load_airframe(config.airframe)
        self.noise = float(data["noise_scale"])
        self.data = _with_vehicle_radius(data, self.airframe)
        self.run_dir = (
            config.out_dir / f"{mission.name}-noise{self.noise:g}-seed{config.seed}{_conditions(self)}"
        )
        self.progress = Progress()
        self.wind_estimates = WindEstimates()
        self._state_listeners: list[Callable[[dict[str, Any]], None]] = [
            self.progress.on_state,
            self.wind_estimates.on_state,
        ]
        self._subs: list[Any] = []
        self.session: Any = None
        self.view: FlightView | None = None
        self.timed_out_s: float | None = None  # wait_for_goal's timeout, when it ran out
        self.early_exits: list[str] = []  # a line for each process that ended before the flight (on exit)

    def add_state_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Also call ``listener(state)`` on every telemetry sample of the companion (on a Zenoh
        thread), from now or from entering the ``with`` block, whichever is later."""
        self._state_listeners.append(listener)  # the one telemetry subscriber calls it (_on_state)

    def __enter__(self) -> "FlightHarness":
        run_dir, config = self.run_dir, self.config
        # first: a rehearsal that cannot be set up (RehearsalError) leaves no process behind
        self._slow = SlowCore(config.slow_core, config.slow_core_by).start() if config.slow_core > 1 else None
        run_dir.mkdir(parents=True, exist_ok=True)
        self._open_view()
        world_file = run_dir / "mission.json"
        world_file.write_text(dumps(self.data, indent=2))
        if self.firmware_files is not None:
            self._prepare_firmware()
        udp, tcp = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
        self.endpoint = f"tcp/127.0.0.1:{tcp}"
        sim_cmd, comp_cmd = self.sim_command(world_file, udp), self.companion_command(world_file, udp)
        self.sim = start_process(sim_cmd + list(config.sim_args), run_dir / "sim.log")
        self.vehicle_port = udp
        if self.vehicle_proxy is not None and self.firmware_files is None:
            comp_cmd[comp_cmd.index("--vehicle-port") + 1] = str(self.vehicle_proxy(("127.0.0.1", udp)))
        self._companion_cmd = comp_cmd
        key = None if config.signing_key is None else load_key_file(config.signing_key)
        self.truth = TruthRecorder(
            ("127.0.0.1", udp), key, on_position=self.view.truth if self.view else None
        )
        self.truth.start()
        if self.firmware_files is not None:
            self._wait_for_vehicle_time(FIRMWARE_ATTITUDE_READY_S, FIRMWARE_BOOT_WAIT_S)
        self.companion_log = "companion.log"  # the newest companion's (restart_companion: companion-N.log)
        self.companion = start_process(comp_cmd, run_dir / self.companion_log)
        self.companions = [self.companion]
        # the core the companion has to itself (the rehearsal's), None: wherever the kernel puts it
        self.companion_core = self._slow.core if self._slow is not None else None
        if self._slow is not None:
            self._slow.pin(self.companion.pid)
            self._slow.keep_off(self.sim.pid)
            self._slow.keep_off()
        self.connect_zenoh()
        self.started = time.monotonic()
        return self

    def _prepare_firmware(self) -> None:
        """The firmware's instance (the first whose ports are all free: its MAVLink port
        ``firmware_url``, PX4's offboard link or ArduCopter's SERIAL0) and its working directory,
        run_dir/firmware, emptied: the firmware keeps its parameters there (eeprom.bin,
        parameters.bson), and each flight boots it as new."""
        if self.config.autopilot == PX4_AUTOPILOT:
            from sim_vehicle.firmware.px4 import OFFBOARD_BASE_PORT, free_px4_instance

            self.firmware_instance = free_px4_instance()
            self.firmware_url = f"udpin:0.0.0.0:{OFFBOARD_BASE_PORT + self.firmware_instance}"
        else:
            from sim_vehicle.firmware.arducopter import MAVLINK_BASE_PORT, PORT_STRIDE, free_instance

            self.firmware_instance = free_instance()
            self.firmware_url = f"tcp:127.0.0.1:{MAVLINK_BASE_PORT + PORT_STRIDE * self.firmware_instance}"
        self.firmware_dir = self.run_dir / "firmware"
        shutil.rmtree(self.firmware_dir, ignore_errors=True)

    def _wait_for_vehicle_time(self, time_s: float, wall_s: float) -> None:
        """Wait until the truth stream's vehicle time reaches ``time_s``, the simulator ends, or
        ``wall_s`` of wall time passes (the flight then goes on and says what went wrong)."""
        deadline = time.monotonic() + wall_s
        while time.monotonic() < deadline and self.sim.poll() is None:
            times_s = self.truth.times_s
            if times_s and times_s[-1] >= time_s:
                return
            time.sleep(0.05)

    def sim_command(self, world_file: Path, udp: int) -> list[str]:
        """The simulator's argv: ``lqgo sim`` on UDP ``udp`` or, with the firmware, ``lqgo sim
        --firmware`` (the firmware's MAVLink on its instance's TCP port, the truth on ``udp``)."""
        config, mission, run_dir = self.config, self.mission, self.run_dir
        common = [
            "--world",
            str(world_file),
            "--port",
            str(udp),
            "--noise-scale",
            f"{self.noise:g}",
            "--seed",
            str(config.seed),
            "--start",
            f"{mission.start[0]:g}",
            f"{mission.start[1]:g}",
            "--summary-json",
            str(run_dir / "sim-summary.json"),
            "--airframe",
            config.airframe,
            "--wind",
            *(repr(float(c)) for c in config.wind.mean_enu_mps),
            "--turbulence",
            config.wind.turbulence,
            "--yaw",
            repr(float(config.yaw_deg)),
        ]
        if self.firmware_files is not None:
            files = self.firmware_files
            which = (
                ["--firmware", str(files.folder)]
                if config.autopilot == PX4_AUTOPILOT
                else ["--firmware", str(files.binary), "--firmware-params", str(files.defaults)]
            )
            firmware = [
                *which,
                "--instance",
                str(self.firmware_instance),
                "--firmware-dir",
                str(self.firmware_dir),  # its console, eeprom.bin, DataFlash logs, kept with the flight
                "--truth-csv",
                str(run_dir / "sim-truth.csv"),  # every IMU period's truth, as the bridge recorded it
            ]
            return lqgo_command("sim", *common, *firmware)
        cmd = lqgo_command(
            "sim",
            *common,
            "--physics",
            config.physics,
            "--autopilot",
            config.autopilot,
            "--estimate-bias",
            *(repr(float(c)) for c in config.estimate_bias_enu_m),
            *(["--lockstep"] if config.lockstep else []),
        )
        return cmd + (["--signing-key", str(config.signing_key)] if config.signing_key is not None else [])

    def companion_command(self, world_file: Path, udp: int) -> list[str]:
        """The companion's argv: on the simulator's UDP port ``udp`` or, with the firmware, on the
        firmware's own MAVLink port (TCP), given the firmware's time to boot, and flying on its
        estimate from where the firmware booted (its EKF's origin: the mission's start)."""
        config, run_dir = self.config, self.run_dir
        if self.firmware_files is None:
            vehicle = ["--vehicle-port", str(udp)]
        else:
            vehicle = ["--vehicle", self.firmware_url]
            vehicle += ["--connect-timeout", f"{config.firmware_connect_timeout_s:g}"]
            if config.estimate != "camera":
                start_x, start_y = self.mission.start[0], self.mission.start[1]
                vehicle += ["--origin", f"{start_x:g}", f"{start_y:g}", "0"]
        cmd = lqgo_command(
            "companion",
            *vehicle,
            "--listen",
            self.endpoint,
            "--constraint",
            config.constraint,
            "--summary-json",
            str(run_dir / "companion-summary.json"),
            "--tlog",
            str(run_dir / "flight.tlog"),
            "--airframe",
            config.airframe,
            "--autopilot",
            config.autopilot,
            "--estimate",
            config.estimate,
            "--world",
            str(world_file),  # the vehicle's own map: the one the simulator flies (docs/safety.md)
        )
        if config.signing_key is not None:
            cmd += ["--signing-key", str(config.signing_key)]
        return cmd + list(config.companion_args)

    def _open_view(self) -> None:
        """The flight's Rerun view (mission.view): recorded to run_dir/flight.rrd unless
        ``record`` is off, streamed to a viewer with ``live_view``; fed from the telemetry, the
        events and the truth."""
        config = self.config
        if not (config.record or config.live_view):
            return
        record = self.run_dir / "flight.rrd" if config.record else None
        self.view = FlightView.open(self.run_dir.name, record, config.live_view)
        self.view.world(self.mission)
        self._state_listeners.append(self.view.state)

    def connect_zenoh(self) -> None:
        """Open the ground station's Zenoh client session to the companion and subscribe its events
        and telemetry once each, for the progress, the view and every state listener (done on
        entering; again after ``disconnect_zenoh``)."""
        self.session = open_session(ZenohSettings.client(self.endpoint))
        vehicle = self.mission.vehicle
        self._subs = [
            subscribe_events(self.session, vehicle, self._on_event),
            subscribe_telemetry(self.session, vehicle, self._on_state),
        ]

    def _on_event(self, event: dict[str, Any]) -> None:
        """One status event (on a Zenoh thread): to the progress, and to the view if there is one."""
        self.progress.on_event(event)
        if self.view is not None:
            self.view.event(event)

    def _on_state(self, state: dict[str, Any]) -> None:
        """One telemetry sample (on a Zenoh thread): to every state listener, in the order added."""
        for listener in list(self._state_listeners):
            listener(state)

    def disconnect_zenoh(self) -> None:
        """Close the ground station's Zenoh session (the companion keeps flying without it)."""
        for sub in self._subs:
            sub.undeclare()
        if self.session is not None:
            self.session.close()
        self._subs, self.session = [], None

    def upload(self, data: dict[str, Any] | bytes, wait_s: float = 120.0) -> dict[str, Any]:
        """Upload a mission, retrying while the companion starts up (with the firmware, also while
        it waits for the firmware's streams: up to its --connect-timeout more). ``wait_s`` of wall
        time is a give-up for a companion that never answers, not a speed: a loaded machine took
        tens of seconds to start one."""
        if self.firmware_files is not None:
            wait_s += self.config.firmware_connect_timeout_s
        deadline = time.monotonic() + wait_s
        while True:
            try:
                return upload_mission(self.session, self.mission.vehicle, data, timeout_s=2.0)
            except TimeoutError as exc:
                if self.companion.poll() is not None or time.monotonic() > deadline:
                    return {"accepted": False, "problems": [f"no companion answered: {exc}"]}

    def restart_companion(self) -> subprocess.Popen:
        """Start another companion process against the same vehicle (after the last one died)."""
        n = len(self.companions)
        cmd = [
            a.replace("companion-summary.json", f"companion-summary-{n}.json").replace(
                "flight.tlog", f"flight-{n}.tlog"
            )
            for a in self._companion_cmd
        ]
        self.companion_log = f"companion-{n}.log"
        self.companion = start_process(cmd, self.run_dir / self.companion_log)
        self.companions.append(self.companion)
        if self._slow is not None:
            self._slow.pin(self.companion.pid)
        return self.companion

    def alive(self) -> bool:
        return self.companion.poll() is None and self.sim.poll() is None and not self.progress.landed.is_set()

    def wait_for_goal(self, timeout_s: float, hover_s: float = 1.0, report=None) -> bool:
        """Wait for ``goal_reached`` and ``hover_s`` of vehicle time after it; False on timeout
        (then ``timed_out_s`` is ``timeout_s``) or once a process has ended or the vehicle failed safe."""
        goal_at: float | None = None
        last_line = 0.0
        deadline = time.monotonic() + timeout_s
        self.timed_out_s = None
        while time.monotonic() < deadline and self.alive():
            now_s = float(self.progress.state.get("time") or 0.0)
            if self.progress.goal.is_set():
                goal_at = now_s if goal_at is None else goal_at
                if now_s - goal_at >= hover_s:
                    return True
            if report and time.monotonic() - last_line > 1.0:
                report("  " + self.progress.line())
                last_line = time.monotonic()
            time.sleep(0.05)
        if self.alive() and not self.progress.goal.is_set():
            self.timed_out_s = timeout_s
        return self.progress.goal.is_set()

    def __exit__(self, *exc: object) -> None:
        try:
            # before they are stopped: which ended on their own
            procs = [("companion", self.companion, self.companion_log), ("simulator", self.sim, "sim.log")]
            self.early_exits = early_exits(procs, self.run_dir)
            self.disconnect_zenoh()
            self.sim_exit, self.companion_exit = stop_processes(self.sim, self.companion)
            self.truth.stop()
            if self.view is not None:
                self.view.close()
        finally:  # the rehearsal's competitors or cgroup go, whatever failed above
            if self._slow is not None:
                self._slow.stop()

    def summary(self, reply: dict[str, Any]) -> dict[str, Any]:
        s = _summarize(self, reply)
        self.truth.write_csv(self.run_dir / "truth.csv")
        s["truth_csv"] = str(self.run_dir / "truth.csv")
        if self.config.record:
            s["recording"] = str(self.run_dir / "flight.rrd")
        if self.truth.positions_m:
            figures = flight_figures(self.mission, self.truth.times_s, self.truth.positions_m, self.run_dir)
            s["figures"] = [str(p) for p in figures + self._wind_figures()]
        (self.run_dir / "summary.json").write_text(dumps(s, indent=2))
        return s

    def _wind_figures(self) -> list[Path]:
        """wind.png when the companion estimated the wind or the air moved (none in still air)."""
        estimated, windy = bool(self.wind_estimates.rows), not self.config.wind.calm
        if not self.truth.winds_enu_mps or not (estimated or windy):
            return []
        truth = self.truth.wind_series()
        return [wind_figure(self.mission.name, self.wind_estimates.arrays(), truth, self.run_dir)]


def fly_end_to_end(name_or_file: str, config: HarnessConfig) -> dict[str, Any]:
    """Fly a shipped or file mission end to end; the summary dict (also in run_dir/summary.json)."""
    mission, data = resolve_mission(name_or_file)
    if config.signing_key is not None:
        load_key_file(config.signing_key)  # a bad key file fails here, with its reason, not in a subprocess
    noise = mission.noise_scale if config.noise_scale is None else config.noise_scale
    data = {**data, "noise_scale": noise}
    say = (lambda *a: None) if config.quiet else (lambda *a: print(*a, flush=True))
    harness = FlightHarness(mission, data, config)
    flown, files = harness.config, harness.firmware_files
    vehicle = (
        f"{flown.physics} physics"
        if files is None
        else f"the firmware {files.binary.name} ({flown.autopilot}) flying {flown.physics} physics"
        + (" (it arms ~25 s after boot)" if flown.autopilot == FIRMWARE_AUTOPILOT else "")
    )
    say(
        f"lqgo fly {mission.name}: noise x{noise:g}, seed {flown.seed}, "
        f"{'lock-step' if flown.lockstep else 'real time'}, {vehicle}, "
        f"airframe {harness.airframe.name}; logs and figures in {harness.run_dir}/"
    )
    with harness:
        reply = harness.upload(harness.data)
        accepted = reply.get("accepted")
        say(
            f"mission upload: {'accepted ' + str(reply.get('mission_id')) if accepted else 'REJECTED'}"
            + ("" if accepted else f" {reply.get('problems')}")
        )
        if reply.get("accepted"):
            harness.wait_for_goal(config.timeout_s, config.hover_after_goal_s, report=say)
    for line in harness.early_exits:
        say(line)
    return harness.summary(reply)


def _firmware_files(firmware: str) -> Any:
    """PX4's folder (:func:`sim_vehicle.firmware.px4.locate_px4`), or ArduCopter's binary
    (``firmware``, "" for $LQGO_ARDUCOPTER) and default parameters
    (:func:`sim_vehicle.firmware.arducopter.locate_firmware`); FirmwareNotFound says what is missing."""
    if _is_px4(firmware):
        from sim_vehicle.firmware.px4 import locate_px4

        return locate_px4(firmware)
    from sim_vehicle.firmware.arducopter import locate_firmware

    return locate_firmware(firmware or None)


def early_exits(procs: list[tuple[str, subprocess.Popen, str]], run_dir: Path) -> list[str]:
    """For each (name, process, log file in ``run_dir``) that has ended, a line with its exit code
    and its log's last line (why): called before the harness stops them."""
    lines = []
    for name, proc, log in procs:
        if proc.poll() is None:
            continue
        text = (run_dir / log).read_text(errors="replace").strip().splitlines() or ["(no output)"]
        lines.append(f"the {name} stopped early (exit {proc.returncode}): {text[-1]}")
    return lines


def _summarize(h: FlightHarness, reply: dict[str, Any]) -> dict[str, Any]:
    mission, truth = h.mission, h.truth
    sim_s = read_json(h.run_dir / "sim-summary.json")
    comp_s = read_json(h.run_dir / "companion-summary.json")
    goal_truth_m = _truth_distance_at_goal(h)
    reached = (
        bool(comp_s.get("goal_reached"))
        and goal_truth_m is not None
        and goal_truth_m < mission.goal_tolerance_m
    )
    why = None if reached else _why_not_reached(h, reply, comp_s, goal_truth_m)
    collisions = sim_s.get("collisions", truth.collisions)
    depth_m = depth_from_clearance(sim_s.get("min_clearance_m"))
    verdict = verdict_of(reached, collisions, depth_m, why, h.progress.failsafes())
    return {
        **verdict.to_dict(),
        "mission": mission.name,
        "noise_scale": h.noise,
        "seed": h.config.seed,
        "lockstep": h.config.lockstep,
        "constraint": h.config.constraint,
        "mission_accepted": bool(reply.get("accepted")),
        "goal_reached": reached,
        "why_not_reached": why,
        "true_distance_at_goal_m": goal_truth_m,
        "time_to_goal_s": comp_s.get("time_to_goal_s"),
        "collisions": collisions,
        "min_clearance_m": sim_s.get("min_clearance_m"),
        "cycle_ms_median": comp_s.get("cycle_ms_median"),
        "cycle_ms_p99": comp_s.get("cycle_ms_p99"),
        "cycle_ms_max": comp_s.get("cycle_ms_max"),
        "overruns": comp_s.get("overruns"),
        "scheduling": comp_s.get("scheduling"),  # the companion's: SCHED_FIFO <priority> or normal
        "skipped_frames": comp_s.get("skipped_frames"),
        "bunched_frames": comp_s.get("bunched_frames"),
        "failsafes": comp_s.get("failsafes"),
        "vehicle_failsafes": sim_s.get("failsafes"),
        "ekf_resets": (comp_s.get("ekf") or {}).get("resets"),
        "sim_time_s": sim_s.get("sim_time_s"),
        "wall_time_s": sim_s.get("wall_time_s"),
        "companion_exit": h.companion_exit,
        "sim_exit": h.sim_exit,
        "events": [e.get("event") for e in h.progress.events],
        "wind_estimate_error_mps": _wind_estimate_error_mps(h),
        "run_dir": str(h.run_dir),
        **run_conditions(h.config.physics, h.airframe.name, h.config.wind, math.radians(h.config.yaw_deg)),
        "autopilot": h.config.autopilot,
        # the firmware's own words for what it is ("ArduCopter V4.6.2"; None: the project's simulator)
        "firmware": sim_s.get("firmware"),
        "estimate": h.config.estimate,
        "estimate_bias_enu_m": [float(c) for c in h.config.estimate_bias_enu_m],
    }


def _why_not_reached(
    h: FlightHarness, reply: dict[str, Any], comp_s: dict[str, Any], goal_truth_m: float | None
) -> str:
    """The summary's ``why_not_reached`` (:func:`why_not_reached`), the truth checked where the
    companion declared the goal."""
    tolerance_m = h.mission.goal_tolerance_m
    truth = (
        "no goal_reached event heard, or no ground truth from the simulator to check it by"
        if goal_truth_m is None
        else f"declared at the goal {goal_truth_m:g} m from it in truth (tolerance {tolerance_m:g} m)"
    )
    return why_not_reached(reply, h.early_exits, h.progress.events, h.timed_out_s, comp_s, truth)


def why_not_reached(
    reply: dict[str, Any],
    stopped_early: list[str],
    events: list[dict[str, Any]],
    timed_out_s: float | None,
    comp_s: dict[str, Any],
    truth_problem: str,
) -> str:
    """Why a vehicle did not reach its goal, in a line: the first of its mission's rejection (the
    upload's ``reply``), a process that ended on its own (:func:`early_exits`), the companion's
    first ``failsafe`` event, the harness's wait timing out, its companion's summary (missing, or
    not at the goal), else ``truth_problem``: what the ground truth says."""
    failsafes = [e for e in events if e.get("event") == "failsafe"]
    if not reply.get("accepted"):
        problems = reply.get("problems") or ["no reason given"]
        return "mission not accepted: " + "; ".join(str(p) for p in problems)
    if stopped_early:
        return "; ".join(stopped_early)
    if failsafes:
        first = failsafes[0]
        return f"failsafe: {first.get('reason')}" + (f", {first['action']}" if first.get("action") else "")
    if timed_out_s is not None:
        return f"no goal_reached within the {timed_out_s:g} s (wall) the harness waited (--timeout)"
    if not comp_s:
        return "the companion left no summary: it was killed, or never wrote one"
    if not comp_s.get("goal_reached"):
        return f"the companion did not reach the goal (it ended in phase {comp_s.get('phase')})"
    return truth_problem


def _with_vehicle_radius(data: dict[str, Any], airframe: Airframe) -> dict[str, Any]:
    """The mission ``data`` with the world's robot radius the airframe makes it (the larger of the two)."""
    world = data["world"]
    radius_m = airframe.vehicle_radius_m(world["robot_radius_m"])
    return {**data, "world": {**world, "robot_radius_m": radius_m}}


def _conditions(h: FlightHarness) -> str:
    """The run folder's suffix for what differs from the paper's still-air flight ("" for none)."""
    config, wind = h.config, h.config.wind
    if config.firmware is not None:  # rotorpy's physics and the autopilot, implied by the firmware
        parts = ["firmware" + ("-px4" if config.autopilot == PX4_AUTOPILOT else "")]
    else:
        parts = [config.physics if config.physics != PhysicsConfig().backend else ""]
        parts.append(config.autopilot if config.autopilot != HarnessConfig().autopilot else "")
    parts.append(config.estimate if config.estimate != HarnessConfig().estimate else "")
    bias = config.estimate_bias_enu_m
    parts.append("bias" + ",".join(f"{c:g}" for c in bias) if any(bias) else "")
    parts.append(h.airframe.name if config.airframe != DEFAULT_AIRFRAME else "")
    parts.append(
        "" if wind.calm else "wind" + ",".join(f"{c:g}" for c in wind.mean_enu_mps) + f"-{wind.turbulence}"
    )
    parts.append(f"yaw{config.yaw_deg:g}" if config.yaw_deg else "")
    return "".join(f"-{part}" for part in parts if part)


def _truth_distance_at_goal(h: FlightHarness) -> float | None:
    """True distance to the goal when the companion declared it reached (m)."""
    event = next((e for e in h.progress.events if e.get("event") == "goal_reached"), None)
    if event is None or not h.truth.positions_m:
        return None
    t_goal = float(event.get("vehicle_time_s") or 0.0)
    k = int(np.argmin(np.abs(np.array(h.truth.times_s) - t_goal)))
    return round(float(np.linalg.norm(np.array(h.truth.positions_m[k]) - h.mission.goal)), 3)


def _wind_estimate_error_mps(h: FlightHarness) -> float | None:
    """RMS (m/s) of the estimated minus the true horizontal wind over the last half of the flight
    (the vehicle-time span of the estimates), the truth interpolated to each estimate's time;
    None when the companion did not estimate the wind."""
    times_s, winds, _ = h.wind_estimates.arrays()
    if times_s.size == 0 or not h.truth.winds_enu_mps:
        return None
    truth_t, truth_w = h.truth.wind_series()
    late = times_s >= 0.5 * (times_s[0] + times_s[-1])
    true_xy = np.column_stack([np.interp(times_s[late], truth_t, truth_w[:, k]) for k in (0, 1)])
    error = winds[late, :2] - true_xy
    return round(float(np.sqrt(np.mean(np.sum(error**2, axis=1)))), 3)
