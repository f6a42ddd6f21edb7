"""`lqgo fly NAME`: the end-to-end demo, as a user would run it by hand.

Starts ``lqgo sim`` and ``lqgo companion`` as separate processes on free loopback ports,
records the simulator's ground truth like a ground station would (LOCAL_POSITION_NED and WIND_COV
from the truth component, never seen by the companion), uploads the mission over Zenoh, shows
progress, stops both at the goal, and summarizes the flight with figures like the paper's Figs. 1,
7, 8, and with the companion's wind estimate (``--estimate-wind``) against the true wind.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from companion.daemon import Phase
from companion.geometry import vehicle_radius_m
from companion.jsonsafe import dumps
from companion.mavlink.signing import load_key_file
from companion.models.airframe import DEFAULT_AIRFRAME, Airframe, load_airframe
from companion.tools.flight_summary import summarize
from companion.tools.launch import CompanionArgs, SimArgs, SimFirmware
from companion.tools.plots import flight_figures, wind_figure
from companion.tools.processes import early_exits, free_port, start_process, start_saying_port, stop_processes
from companion.tools.processes import read_json as read_json  # the tests read summaries with it
from companion.tools.rehearsal import SlowCore
from companion.tools.truth import TruthRecorder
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
from sim_vehicle.config import PhysicsConfig, WindConfig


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


FLIGHT_PHASES = frozenset(p.value for p in Phase if p.airborne)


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
        has the robot radius the airframe makes it (:func:`with_vehicle_radius`); a bad
        airframe raises :class:`~companion.models.airframe.AirframeError` here, before any process starts."""
        self.vehicle_proxy = vehicle_proxy
        config = flown_config(config)
        self.mission, self.config = mission, config
        # the firmware's binary and parameters, found now: a missing one fails before any process starts
        self.firmware_files = None if config.firmware is None else _firmware_files(config.firmware)
        self.airframe = load_airframe(config.airframe)
        self.noise = float(data["noise_scale"])
        self.data = with_vehicle_radius(data, self.airframe)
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
        self.endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        try:
            self.sim, udp = self._start_sim(world_file)
        except OSError:  # it never said its port, and is stopped
            self._release()
            raise
        self.vehicle_port = udp
        if self.vehicle_proxy is not None and self.firmware_files is None:
            self._companion_args = replace(
                self._companion_args_for(world_file, udp), vehicle_port=self.vehicle_proxy(("127.0.0.1", udp))
            )
        else:
            self._companion_args = self._companion_args_for(world_file, udp)
        comp_cmd = self._companion_args.to_argv()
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

    def _start_sim(self, world_file: Path) -> tuple[subprocess.Popen, int]:
        """The simulator and its UDP port (with the firmware, its truth stream's): the one it
        bound (``--port 0``) and said on a pipe (:func:`~companion.tools.processes.start_saying_port`);
        OSError if it never said."""
        log = self.run_dir / "sim.log"
        return start_saying_port(lambda fd: self.sim_command(world_file, 0, port_fd=fd), log)

    def sim_command(self, world_file: Path, udp: int, port_fd: int | None = None) -> list[str]:
        """The simulator's argv: ``lqgo sim`` on UDP ``udp`` (0: a port it picks and says on
        file descriptor ``port_fd``) or, with the firmware, ``lqgo sim --firmware`` (the
        firmware's MAVLink on its instance's TCP port, the truth on ``udp``); the configuration's
        ``sim_args`` last."""
        config, mission, run_dir = self.config, self.mission, self.run_dir
        common = SimArgs(
            world=world_file,
            port=udp,
            port_fd=port_fd,
            starts=((mission.start[0], mission.start[1]),),
            noise_scale=self.noise,
            seed=config.seed,
            summary_json=run_dir / "sim-summary.json",
            airframe=config.airframe,
            yaw_deg=config.yaw_deg,
            wind_enu_mps=config.wind.mean_enu_mps,
            turbulence=config.wind.turbulence,
            extra=tuple(config.sim_args),
        )
        if self.firmware_files is not None:
            files = self.firmware_files
            px4 = config.autopilot == PX4_AUTOPILOT
            firmware = SimFirmware(
                firmware=files.folder if px4 else files.binary,
                firmware_params=None if px4 else files.defaults,
                instance=self.firmware_instance,
                # its console, eeprom.bin, DataFlash logs, kept with the flight
                firmware_dir=self.firmware_dir,
                truth_csv=run_dir / "sim-truth.csv",  # every IMU period's truth, as the bridge recorded it
            )
            return replace(common, firmware=firmware).to_argv()
        return replace(
            common,
            physics=config.physics,
            autopilot=config.autopilot,
            estimate_bias_enu_m=config.estimate_bias_enu_m,
            lockstep=config.lockstep,
            signing_key=config.signing_key,
        ).to_argv()

    def companion_command(self, world_file: Path, udp: int) -> list[str]:
        """The companion's argv (:meth:`_companion_args_for`)."""
        return self._companion_args_for(world_file, udp).to_argv()

    def _companion_args_for(self, world_file: Path, udp: int) -> CompanionArgs:
        """The companion's arguments: on the simulator's UDP port ``udp`` or, with the firmware, on
        the firmware's own MAVLink port (TCP), given the firmware's time to boot, and flying on its
        estimate from where the firmware booted (its EKF's origin: the mission's start)."""
        config, run_dir = self.config, self.run_dir
        if self.firmware_files is None:
            vehicle = CompanionArgs(world_file, vehicle_port=udp)
        else:
            start_x, start_y = self.mission.start[0], self.mission.start[1]
            vehicle = CompanionArgs(
                world_file,
                vehicle=self.firmware_url,
                connect_timeout_s=config.firmware_connect_timeout_s,
                origin_enu_m=None if config.estimate == "camera" else (start_x, start_y, 0.0),
            )
        return replace(
            vehicle,
            listen=self.endpoint,
            constraint=config.constraint,
            summary_json=run_dir / "companion-summary.json",
            tlog=run_dir / "flight.tlog",
            airframe=config.airframe,
            autopilot=config.autopilot,
            estimate=config.estimate,
            signing_key=config.signing_key,
            extra=tuple(config.companion_args),
        )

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
        run_dir = self.run_dir
        restarted = replace(
            self._companion_args,
            summary_json=run_dir / f"companion-summary-{n}.json",
            tlog=run_dir / f"flight-{n}.tlog",
        )
        self.companion_log = f"companion-{n}.log"
        self.companion = start_process(restarted.to_argv(), run_dir / self.companion_log)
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
        finally:
            self._release()

    def _release(self) -> None:
        """Close the view; the rehearsal's competitors or cgroup go, whatever failed before."""
        try:
            if self.view is not None:
                self.view.close()
        finally:
            if self._slow is not None:
                self._slow.stop()

    def summary(self, reply: dict[str, Any]) -> dict[str, Any]:
        s = summarize(self, reply)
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


def with_vehicle_radius(data: dict[str, Any], airframe: Airframe) -> dict[str, Any]:
    """The mission ``data`` with the world's robot radius the airframe makes it
    (:func:`companion.geometry.vehicle_radius_m`)."""
    world = data["world"]
    radius_m = vehicle_radius_m(world["robot_radius_m"], airframe.params.robot_radius_m)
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
