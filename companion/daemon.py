"""The companion daemon: vehicle link + EKF + LQG-Obstacle control + Zenoh missions and telemetry.

One control cycle per camera frame (30 Hz): the frame's IMU and camera messages update the
EKF, the controller (:mod:`companion.control.controller`) picks the target and u, and the setpoint
that answers the frame goes out with the frame's vehicle time. Only the newest frame is acted
on: frames that queued up behind a slow cycle are skipped (counted), and a cycle still running
when the next frame arrives is an overrun: its setpoint, computed from data a frame old, is not
sent (the vehicle keeps the previous one). This works for both clocks: in real time the next
frame comes 33 ms later; a lock-step vehicle waits for the answer.

Flight sequence: an accepted mission (Zenoh queryable ``lqgo/<id>/mission``) -> stream
setpoints -> OFFBOARD -> arm -> fly the guiding path -> hover at the goal ("goal_reached").
A new mission replaces the flying one only after it validates. A frame whose camera message
is missing is answered at its IMU time with the EKF coasting (P grows, so the LQG-Obstacle
grows and the vehicle slows); no camera frame for ``camera_timeout_s`` of vehicle time: the
companion flies the camera-loss failsafe (:mod:`companion.control.failsafe`: hold on IMU dead
reckoning, after ``camera_descend_s`` more back to a clear column and down) and disarms on the
floor, publishing ``failsafe`` events (docs/faults.md). The vehicle's own offboard-loss
failsafe covers a dead companion.

Never die in flight (docs/safety.md). The controller turns a numerical failure of its own cycle
into a hold flown with its last good model; the daemon's cycle turns any other exception into
that hold too (idle before take-off); and the loop catches whatever escapes a cycle. Every such
fault is counted (``controller_faults``), logged on stderr and published as a ``controller_fault``
event, and normal control resumes, with a ``controller_recovered`` event, on the first cycle that
succeeds. The EKF never holds a non-finite estimate (it resets from its last good one); every
reset is logged and published as an ``ekf_reset`` event with its reason. No exception ends the
loop but KeyboardInterrupt and SystemExit (which are not ``Exception``s).
"""

from __future__ import annotations

import enum
import gc
import json
import logging
import math
import sys
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

# the selection's compiled kernels, loaded (on a fresh install: compiled, seconds) before the daemon
# answers a mission, not while it accepts one; a ground station's `lqgo fly` does it once for all
# the companions it starts (companion/lqg/spheres.py)
import companion.lqg.spheres  # noqa: F401
from companion.control.controller import (
    NUMERICAL_ERRORS,
    ControllerConfig,
    ControlStep,
    LqgObstacleController,
    describe_fault,
)
from companion.control.failsafe import CameraLossFailsafe, FailsafeConfig, clear_columns
from companion.control.neighbours import NeighbourTable, SharedPrediction
from companion.control.prewarm import PrewarmWorker
from companion.control.quadrotor_lqg import Key
from companion.estimation.ekf import EKF, EkfConfig, EkfReset, noise_scale_for
from companion.link import (
    ARM_COMMAND,
    DISARM_COMMAND,
    CameraMeasurement,
    CommandResult,
    ImuMeasurement,
    LinkConfig,
    StatusText,
    Streams,
    VehicleLink,
    VehicleReboot,
    VehicleStatus,
)
from companion.lqg import merged_intervals
from companion.mavlink.odometry import OdometryEstimate
from companion.models import quadrotor as quad
from companion.models.wind import WIND
from companion.scheduling import CollectorPauses, enter_realtime, freeze_long_lived, promote_loop
from mission.schema import Mission, MissionError
from mission.world import World, world_problems
from mission.zenoh_config import WARNING_EVENTS, ZenohSettings
from mission.zenoh_io import MissionServer, PredictionExchange, TelemetryPublisher, open_session

Array = NDArray[np.float64]
CAMERA_PERIOD_S = 1.0 / 30.0  # the overhead camera's frame period
REALTIME_SWITCH_INTERVAL_S = 0.001  # sys.setswitchinterval under --realtime-priority (Python's: 5 ms)
# an overrun's log line (lqgo soak reads it back with this very format: companion.tools.soak.overruns_in_log)
OVERRUN_LINE = (
    "companion: overrun: %.1f ms since the frame was received, %.1f ms of them computing (EKF %.1f ms, "
    "relinearization %.1f ms, selection %.1f ms, cycle %.1f ms; garbage collector pauses since the last "
    "cycle %.1f ms)"
)
TELEMETRY_PREDICTION_DT_S = 0.25  # telemetry's prediction every this much (s): 16 points over 4 s
_EDGES_MS = np.geomspace(1e-3, 1e4, 1401)  # cycle-time histogram bin edges (ms)
_LOOP_FAULT_PAUSE_S = 0.01  # after an exception escaped an iteration: no busy loop if it repeats
_log = logging.getLogger(__name__)  # WARNING and above reach stderr even unconfigured


def _loggable(value: Any) -> str:
    """A field for a log line: arrays and floats rounded, text as it is."""
    if isinstance(value, (np.ndarray, list, tuple)):
        return str(np.round(np.asarray(value, dtype=float), 3).tolist())
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def _kind_of(reason: str) -> str:
    """The exception type a ``describe_fault`` reason starts with."""
    return reason.split(":", 1)[0]


def _wind_fields(ekf: EKF) -> dict[str, Array | None]:
    """Telemetry's wind: the EKF's estimate (world ENU, m/s) and the square roots of its variances
    (m/s); both None without a wind state."""
    wind_enu_mps = ekf.wind_enu_mps()
    sigma_mps = None if wind_enu_mps is None else np.sqrt(np.diag(ekf.P)[WIND])
    return {"wind_enu_mps": wind_enu_mps, "wind_sigma_mps": sigma_mps}


def _prediction_fields(times_s: Array, mean_m: Array, cov_m2: Array) -> dict[str, Any]:
    """Telemetry's ``prediction``: the closed-loop prediction toward the chosen target every
    ``TELEMETRY_PREDICTION_DT_S`` of its grid (s after the sample's ``time``), with the mean
    configurations (m) and their covariances (m^2, 3x3 each), world frame."""
    stride = max(1, round(TELEMETRY_PREDICTION_DT_S / float(times_s[0])))
    pick = slice(stride - 1, None, stride)
    return {"times_s": times_s[pick], "mean_m": mean_m[pick], "cov_m2": cov_m2[pick]}


class AutopilotMismatch(RuntimeError):
    """The vehicle's autopilot is not the one the companion was told to expect."""


class Phase(enum.Enum):
    IDLE = "idle"  # no mission: nothing is commanded
    STARTING = "starting"  # streaming setpoints before OFFBOARD + arm
    FLYING = "flying"
    AT_GOAL = "at_goal"  # hovering at the goal
    HOLDING = "holding"  # camera lost: holding position on IMU dead reckoning, then descending
    LANDED = "landed"  # the vehicle left OFFBOARD or disarmed (its failsafe); waits for a mission


@dataclass(frozen=True)
class CompanionConfig:
    link: LinkConfig = field(default_factory=LinkConfig)
    zenoh: ZenohSettings = field(default_factory=ZenohSettings.server)
    vehicle_id: int = 1
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    connect_timeout_s: float = 10.0
    # the estimate flown on (companion.link.ESTIMATES): "camera", the paper's EKF of the overhead
    # camera and the IMU, or "odometry", the autopilot's own (ODOMETRY's x-hat and P, the IMU between)
    estimate: str = "camera"
    # the autopilot the vehicle must be ("px4", "ardupilot": companion.mavlink.autopilots); None:
    # whichever its HEARTBEAT says
    autopilot: str | None = None
    camera_timeout_s: float = 1.0  # vehicle time without a camera frame before HOLDING (+ failsafe event)
    camera_descend_s: float = 3.0  # vehicle time HOLDING without the camera before descending to the floor
    descent_mps: float = 0.3  # the descent's target at most this far (m) ahead of the estimate
    camera_grace_s: float = 0.015  # wall time a camera message may trail its frame's IMU, then dead reckoning
    telemetry_hz: float = 10.0
    start_frames: int = 10  # setpoint frames streamed before asking for OFFBOARD
    ekf_noise_scale: float = 1.0  # until a mission says what noise to expect
    # A mission accepted while the vehicle hovers at a goal starts once the prewarm process has
    # built the models of its first ``warm_cells`` cells along the path, or after ``warm_wait_s``
    # (wall) at most: started at once, its first cycles built them in the loop (the rehearsed
    # slow-core soak's overruns, docs/benchmarks.md)
    warm_cells: int = 12
    warm_wait_s: float = 1.0
    fault_report_s: float = 1.0  # a fault that persists is logged and published at most this often
    link_silent_s: float = 1.0  # wall time without a message from the vehicle before link_lost
    summary_path: Path | None = None
    # The vehicle's obstacle map (``--world FILE``): a mission must keep it (mission.world.world_problems).
    # None only with world_from_mission (``--world-from-mission``, for demos): the first accepted
    # mission's world becomes the known one, and every later mission must keep that.
    world: World | None = None
    world_from_mission: bool = False
    # SCHED_FIFO priority (2-99) of the loop, its other threads one lower (companion.scheduling); None:
    # the default policy
    realtime_priority: int | None = None


@dataclass(frozen=True)
class AcceptedMission:
    """A mission accepted on Zenoh's thread, with what the loop needs worked out there, never in a
    cycle: its controller (first model and gains) and the camera-loss failsafe's descent columns
    (``failsafe.clear_columns``). Its prewarm starts there too."""

    controller: LqgObstacleController
    columns: Array
    first_cells: tuple[Key, ...] = ()  # the models its first stretch needs (queued first to prewarm)
    accepted_wall: float = field(default_factory=time.monotonic)

    def warm(self, now: float, wait_s: float) -> bool:
        """Its first stretch's models are built (by the prewarm process), or ``wait_s`` has passed
        since it was accepted: a mission swapped in at a hover may start."""
        lqg = self.controller.lqg
        return now - self.accepted_wall >= wait_s or all(lqg.known(key) for key in self.first_cells)


@dataclass
class CycleStats:
    """Timing of the control cycles (ms) and the deadline counters, in constant memory and time:
    whole-run percentiles come from log-spaced histograms (bins 1.2 % wide), so a long flight
    neither grows the daemon nor slows its statistics (docs/faults.md, soak)."""

    overruns: int = 0  # cycles longer than one frame (their setpoint was not sent)
    skipped_frames: int = 0  # camera frames superseded by a newer one before they were acted on
    # frames overtaken by the next one within a cycle shorter than a frame: the vehicle's stream came
    # bunched, not the companion late (their setpoint was not sent either)
    bunched_frames: int = 0
    count: int = 0
    last_ms: float | None = None
    max_ms: float = float("nan")
    _cycle_hist: np.ndarray = field(default_factory=lambda: np.zeros(len(_EDGES_MS) + 1, dtype=np.int64))
    _ekf_hist: np.ndarray = field(default_factory=lambda: np.zeros(len(_EDGES_MS) + 1, dtype=np.int64))

    def add(self, ekf_ms: float, cycle_ms: float) -> None:
        self.count += 1
        self.last_ms = cycle_ms
        self.max_ms = cycle_ms if self.count == 1 else max(self.max_ms, cycle_ms)
        self._cycle_hist[np.searchsorted(_EDGES_MS, cycle_ms)] += 1
        self._ekf_hist[np.searchsorted(_EDGES_MS, ekf_ms)] += 1

    def percentile(self, q: float, of_ekf: bool = False) -> float:
        """The q-th percentile of the cycle (or EKF) times so far: its bin's geometric centre."""
        if not self.count:
            return float("nan")
        hist = self._ekf_hist if of_ekf else self._cycle_hist
        k = int(np.searchsorted(np.cumsum(hist), q / 100.0 * self.count))
        value = float(
            _EDGES_MS[0]
            if k == 0
            else _EDGES_MS[-1]
            if k >= len(_EDGES_MS)
            else np.sqrt(_EDGES_MS[k - 1] * _EDGES_MS[k])
        )
        return value if of_ekf else min(value, self.max_ms)


@dataclass
class FaultLog:
    """Faults and when to report them: the first of an episode (faults with no good cycle between
    them), one of a new kind, else at most every ``report_every_s``."""

    report_every_s: float
    count: int = 0  # all faults, every episode
    episodes: int = 0
    _since_s: float | None = None  # when the current episode began (None: none under way)
    _in_episode: int = 0
    _kind: str | None = None
    _reported_s: float = -math.inf

    def fault(self, kind: str, time_s: float) -> bool:
        """Count a fault of ``kind`` (what tells faults apart for reporting, e.g. its stage and
        exception type) at ``time_s``; True if it is to be reported now."""
        self.count += 1
        if self._since_s is None:
            self._since_s, self._in_episode = time_s, 0
            self.episodes += 1
        self._in_episode += 1
        due = kind != self._kind or time_s - self._reported_s >= self.report_every_s
        if due:
            self._kind, self._reported_s = kind, time_s
        return due

    def recover(self, time_s: float) -> tuple[int, float] | None:
        """End the current episode, if one is under way: (its faults, its duration in s)."""
        if self._since_s is None:
            return None
        episode = (self._in_episode, time_s - self._since_s)
        self._since_s, self._kind, self._reported_s = None, None, -math.inf
        return episode


@dataclass
class FlightLog:
    """What happened, for the summary."""

    mission_id: str | None = None
    # vehicle time the flying mission started: at arming, or when it was swapped in in the air
    started_time_s: float | None = None
    goal_time_s: float | None = None
    failsafes: int = 0
    collisions_reported: int = 0
    status_texts: list[str] = field(default_factory=list)


class Companion:
    """The daemon. ``run(stop)`` blocks until ``stop`` is set; returns the summary dict."""

    def __init__(self, config: CompanionConfig, params: quad.QuadrotorParams | None = None):
        if config.world is None and not config.world_from_mission:
            raise ValueError(
                "no obstacle map: give the vehicle's world (--world FILE), or --world-from-mission to "
                "trust each mission's own (demos only)"
            )
        self.config = config
        # before any thread starts (Zenoh's, the prewarm executor's): they inherit it
        priority = config.realtime_priority
        self.scheduling = "normal" if priority is None else enter_realtime(priority)
        if self.scheduling.startswith("SCHED_FIFO"):
            # a thread holding the interpreter's lock gives it up to the loop within 1 ms of running,
            # not Python's 5 ms: on a slow core 5 ms of another thread is a frame's worth of waiting
            sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
        self._prewarm = PrewarmWorker()  # a process of its own (it lowers its own priority)
        self._prewarm.spawn()
        self.collector = CollectorPauses().install()  # the garbage collector's pauses (summary)
        self._known_world = config.world  # what every mission must keep (CompanionConfig.world)
        self.params = params or quad.QuadrotorParams()
        # what a control cycle answers: the camera's frames (the paper's EKF), or the autopilot's
        # ODOMETRY (its estimate as x-hat and P: CompanionConfig.estimate)
        odometry = config.estimate == "odometry"
        self._frame_type: type = OdometryEstimate if odometry else CameraMeasurement
        self._source = "odometry" if odometry else "camera"
        self.link = VehicleLink(replace(config.link, odometry=odometry))
        self.session = open_session(config.zenoh)
        self.telemetry = TelemetryPublisher(self.session, config.vehicle_id)
        # the other vehicles' predictions, and this one's shared every cycle (neighbours.py)
        self.neighbours = NeighbourTable(config.vehicle_id)
        self.predictions = PredictionExchange(self.session, config.vehicle_id, self.neighbours.offer)
        self._lock = threading.Lock()
        # the newest accepted mission's controller and descent columns (failsafe.clear_columns), and
        # the flying one's: computed when a mission is accepted, never in the control cycle
        self._pending: AcceptedMission | None = None
        self._columns: Array | None = None
        self._controller: LqgObstacleController | None = None
        self.server = MissionServer(
            self.session, config.vehicle_id, self._accept, self._current, self.telemetry
        )
        self.phase = Phase.IDLE
        self.stats = CycleStats()
        self.log = FlightLog()
        self.faults = FaultLog(config.fault_report_s)  # cycles flown as a hold because they failed
        self.loop_faults = FaultLog(config.fault_report_s)  # exceptions that escaped an iteration (wall s)
        self._ekf_resets = FaultLog(config.fault_report_s)  # for rate-limiting their reports
        self.ekf: EKF | None = None
        self.status: VehicleStatus | None = None
        self._u = np.zeros(quad.N_INPUT)  # the input in force (what the vehicle was last sent)
        self._last_step: ControlStep | None = None
        self._paused_ms = 0.0  # the garbage collector's pauses until the last cycle (CollectorPauses)
        self._frames_streamed = 0
        self._last_frame_ms: int | None = None  # vehicle time of the newest camera frame
        self._answered_ms = -1  # vehicle time of the newest frame a setpoint answered
        self._backlog: list = []  # received while finishing a cycle, processed next
        self._last_send_wall = 0.0
        self._next_telemetry = 0.0
        self._last_imu_ms: int | None = None  # vehicle time of the newest IMU sample (rounded up, as frames)
        self._last_imu_wall = 0.0
        self._failsafe_config = FailsafeConfig(
            descend_after_s=config.camera_descend_s, descent_lookahead_m=config.descent_mps
        )
        self._failsafe: CameraLossFailsafe | None = None  # flying while HOLDING (camera lost)
        # where the failsafe touched down (position m, its covariance m^2), shared while it sits there
        self._touchdown: tuple[Array, Array] | None = None
        self._status_suspect = False  # the last HEARTBEAT said not OFFBOARD/armed while flying
        self._last_camera_s = 0.0  # vehicle time of the newest camera frame (s)
        self._queued_id: str | None = None  # the pending mission a mission_queued event announced
        # the command under way: the rate mode ("OFFBOARD", "GUIDED_NOGPS"), "arm" or "disarm"
        self._command: str | None = None
        self._frame_owed = False  # armed while the current frame was held back (_cycle): answer it
        self._last_heard_wall = time.monotonic()  # when the vehicle last sent anything (wall s)
        self._received_wall = 0.0  # when the items the loop is working on were received (wall s)
        self._received_cpu_s = 0.0  # the loop thread's CPU time then (s)
        self._backlog_wall = 0.0  # when the backlog was received
        self._link_lost_at: float | None = None  # set while the vehicle is silent (link_lost)

    # ----- missions (called on Zenoh's threads) ---------------------------------------------
    def _accept(self, mission: Mission) -> None:
        """Check a mission against the vehicle's world and build its controller (its first model
        and gains: one that cannot be controlled is refused here); the loop takes it. Raises
        MissionError, with every reason, for a mission whose world does not keep the known one."""
        with self._lock:
            known = self._known_world
        problems = [] if known is None else world_problems(known, mission.world)
        if problems:
            raise MissionError(problems)
        controller = LqgObstacleController(mission, self.params, self.config.controller)
        columns = clear_columns(controller, self._failsafe_config)
        accepted = AcceptedMission(controller, columns, self._start_prewarm(controller))
        with self._lock:
            self._pending = accepted
            if self.config.world_from_mission:
                self._known_world = mission.world  # it keeps the one before: the map only grows

    def _current(self) -> Mission | None:
        """The newest accepted mission (about to fly, or flying)."""
        with self._lock:
            controller = self._pending.controller if self._pending else self._controller
        return controller.mission if controller else None

    def _take_pending(self) -> None:
        """Start (or swap in) the newest accepted mission when it is safe to: never while HOLDING
        (the failsafe flies the old world's fallback and descent; the mission waits until the
        camera is back or the vehicle has landed), and from IDLE or LANDED only with the vehicle
        disarmed on the floor, unless the upload says ``take_over_airborne`` (docs/safety.md).
        A mission that has to wait is queued, with a ``mission_queued`` event."""
        with self._lock:
            pending = self._pending
        if pending is None:
            return
        controller, columns = pending.controller, pending.columns
        if self.phase == Phase.AT_GOAL and not pending.warm(time.monotonic(), self.config.warm_wait_s):
            return  # hovering: the next mission starts once its first models are built, not before
        wait = self._start_blocked(controller.mission)
        if wait is not None:
            if self._queued_id != controller.mission.mission_id:
                self._queued_id = controller.mission.mission_id
                self._event("mission_queued", mission_id=self._queued_id, reason=wait)
            return
        ekf, noise_scale = self.ekf, noise_scale_for(controller.mission.noise_scale)
        if ekf is not None and ekf.noise_scale != noise_scale:
            # retuned to the mission's noise, built before anything is committed: a failure leaves
            # the mission pending
            ekf = EKF(ekf.x, ekf.P, ekf.time_s, self.params, noise_scale, ekf.config)
        with self._lock:
            if self._pending is pending:
                self._pending = None
        self._controller, self._columns, self.ekf, self._queued_id = controller, columns, ekf, None
        self.log.mission_id = controller.mission.mission_id
        self.log.goal_time_s = None
        if self.phase in (Phase.IDLE, Phase.LANDED):
            self.phase, self._frames_streamed = Phase.STARTING, 0
        elif self.phase in (Phase.AT_GOAL, Phase.FLYING):
            self.phase, self.log.started_time_s = Phase.FLYING, self.ekf.time_s

    def _start_prewarm(self, controller: LqgObstacleController) -> tuple[Key, ...]:
        """Build the models along the accepted mission's path (at the estimate's heading) in the
        prewarm process, ahead of the vehicle: no cache miss in flight (docs/benchmarks.md). The cells
        of the mission accepted before that are not built yet are dropped (a mission that waits,
        queued, takes the prewarm from the one flying, which has been building its cells since it was
        accepted). A failure here only loses the head start: the cycle builds what it needs. The
        cells of the path's first stretch (``CompanionConfig.warm_cells``), queued first."""
        ekf = self.ekf
        yaw_rad = quad.yaw_of(ekf.x[quad.R]) if ekf is not None else 0.0
        try:
            cells = controller.cells_along_path(yaw_rad if math.isfinite(yaw_rad) else 0.0)
            queued = self._prewarm.start(controller, cells)
        except Exception as exc:  # only a lost head start: the cycle builds what it needs
            _log.warning("companion: prewarm not started: %s", describe_fault(exc))
            return ()
        _log.info("companion: prewarming %d models along %s", queued, controller.mission.name or "the path")
        return tuple(cells[: min(queued, self.config.warm_cells)])

    def _start_blocked(self, mission: Mission) -> str | None:
        """Why ``mission`` cannot start now, or None if it can."""
        if self.phase == Phase.HOLDING:
            return "the camera-loss failsafe is flying: it starts when the camera is back, or after landing"
        if self.phase not in (Phase.IDLE, Phase.LANDED) or mission.take_over_airborne:
            return None
        take_over = " (or upload it with take_over_airborne)"
        if self.status is not None and self.status.armed:
            return f"the vehicle is armed: it starts once the vehicle is disarmed on the floor{take_over}"
        if self.ekf is not None and not self._on_floor():
            return f"the vehicle is off the floor: it starts once it has landed and disarmed{take_over}"
        return None

    def _first_estimate(self, streams: Streams) -> EKF:
        """The filter at the first frame: at the camera's fix, or the autopilot's estimate."""
        noise_scale = noise_scale_for(self.config.ekf_noise_scale)
        config = EkfConfig(wind=self.config.controller.lqg.wind)  # the controller's model's states
        if streams.odometry is not None:
            return EKF.from_odometry(streams.odometry, self.params, noise_scale, config=config)
        cam = streams.camera
        return EKF.from_camera(
            cam.b,
            cam.rho_rad,
            streams.attitude.yaw_rad,
            self.params,
            noise_scale,
            time_s=cam.time_s,
            altitude_m=streams.imu.altitude_m,
            config=config,
        )

    def _prepare_autopilot(self) -> None:
        """Check the autopilot is the one asked for (``CompanionConfig.autopilot``) and set what it
        needs before flying (ArduPilot: GUID_OPTIONS' thrust bit); an ``autopilot`` event says which.
        Raises AutopilotMismatch, ParamRejected or LinkTimeout: the companion cannot fly this vehicle."""
        dialect, wanted = self.link.dialect, self.config.autopilot
        if wanted is not None and wanted != dialect.name:
            raise AutopilotMismatch(
                f"the vehicle's HEARTBEAT says autopilot {dialect.mav_autopilot} ({dialect.name}), "
                f"not {wanted}"
            )
        changed = self.link.ensure_bits()
        self._event(
            "autopilot", name=dialect.name, rate_mode=dialect.rate_mode, params_set="; ".join(changed)
        )

    def _on_floor(self) -> bool:
        """The estimate is on the floor (the failsafe's land detector, FailsafeConfig.on_floor)."""
        return self._failsafe_config.on_floor(self.ekf.x)

    # ----- the loop -------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> dict[str, Any]:
        streams = self.link.connect(self.config.connect_timeout_s)
        self.status = streams.status
        self._prepare_autopilot()
        self.ekf = self._first_estimate(streams)
        frame = streams.odometry or streams.camera
        self._last_frame_ms, self._last_camera_s = frame.time_boot_ms, frame.time_s
        self._raise_loop()
        self.collector.frozen = freeze_long_lived()  # a full collection in flight scans only what comes later
        try:
            while not stop.is_set():
                try:
                    self._iterate()
                except Exception as exc:  # the loop never ends on a fault; KeyboardInterrupt, SystemExit do
                    self._loop_fault(exc)
                    stop.wait(_LOOP_FAULT_PAUSE_S)
                else:
                    self.loop_faults.recover(time.monotonic())
        finally:
            summary = self.summary()
            if self.config.summary_path:
                Path(self.config.summary_path).write_text(json.dumps(summary, indent=2))
        return summary

    def _raise_loop(self) -> None:
        """Under SCHED_FIFO, raise this thread (the loop's) above the daemon's others; a
        ``realtime_refused`` event if real time was asked for and is not all there."""
        priority = self.config.realtime_priority
        if priority is None:
            return
        if self.scheduling.startswith("SCHED_FIFO"):
            try:
                promote_loop(priority)
            except OSError as exc:  # e.g. LimitRTPRIO below P: the loop stays at P - 1 with the rest
                self.scheduling = f"SCHED_FIFO {priority - 1} (the loop not raised to {priority}: {exc})"
        if self.scheduling != f"SCHED_FIFO {priority}":
            self._event("realtime_refused", scheduling=self.scheduling)

    def _iterate(self) -> None:
        newest: CameraMeasurement | OdometryEstimate | None = None
        timeout_s = 0.0 if self._backlog else self._poll_timeout_s()
        backlog, backlog_wall = self._backlog, self._backlog_wall
        items, self._backlog = backlog + self.link.poll(timeout_s), []
        # when what the loop works on was received: a backlog at the end of the last cycle's poll,
        # else now, when the poll returned with it (not before the poll's wait for it)
        self._received_wall = backlog_wall if backlog else time.monotonic()
        self._received_cpu_s = time.thread_time()  # the loop's own CPU time from here (overrun lines)
        self._watch_link(bool(items), time.monotonic())
        ekf_start = time.perf_counter()
        for item in items:
            if isinstance(item, (ImuMeasurement, CameraMeasurement, OdometryEstimate)):
                if not isinstance(item, (ImuMeasurement, self._frame_type)):
                    continue  # the other source's frames (a LANDING_TARGET while flying on ODOMETRY)
                self._estimate(item)
                if isinstance(item, self._frame_type):
                    if -(-item.time_usec // 1000) <= self._answered_ms:
                        continue  # its frame was already answered by dead reckoning (the camera came late)
                    self.stats.skipped_frames += newest is not None
                    newest = item
                else:
                    self._last_imu_ms, self._last_imu_wall = -(-item.time_usec // 1000), time.monotonic()
            elif isinstance(item, VehicleStatus):
                self._on_status(item)
            elif isinstance(item, StatusText):
                self._on_statustext(item)
            elif isinstance(item, CommandResult):
                self._on_command_result(item)
            elif isinstance(item, VehicleReboot):
                self._on_vehicle_clock_restart(item)
                newest = None  # a frame before it is on the old clock
        ekf_ms = 1e3 * (time.perf_counter() - ekf_start)
        self._report_ekf_resets()
        self._take_pending()
        now = time.monotonic()
        if newest is not None:
            self._last_frame_ms, self._last_camera_s = newest.time_boot_ms, newest.time_s
            if self.phase == Phase.HOLDING:
                self.phase, self._failsafe = Phase.FLYING, None
                self._event("camera_restored", mission_id=self.log.mission_id, vehicle_time_s=newest.time_s)
            elif self.phase == Phase.LANDED:
                self._refine_touchdown()
            self._cycle(newest.time_boot_ms, ekf_ms)
        elif (
            (self.phase == Phase.STARTING or self._frame_owed)
            and self._last_frame_ms is not None
            and (self._answered_ms < self._last_frame_ms or now - self._last_send_wall > 0.5)
        ):
            # A lock-step vehicle holds time until a setpoint answers its current frame (and the
            # frame the arming ACK came in is owed an answer once FLYING).
            self._cycle(self._last_frame_ms, ekf_ms)
        elif self._camera_overdue(now):
            self._dead_reckoning_cycle(ekf_ms)
        if now >= self._next_telemetry:
            self._next_telemetry = now + 1.0 / self.config.telemetry_hz
            self._publish_state()
            if self.phase != Phase.HOLDING and self.status is not None and not self.status.armed:
                self._share(None)  # landed (or starting again from there): at the telemetry's rate

    def _watch_link(self, heard: bool, now: float) -> None:
        """In flight, ``link_lost`` after ``link_silent_s`` of wall time without a message from the
        vehicle, ``link_restored`` (with the gap) when one comes again: a line each in the log. (On
        the floor a lock-step vehicle may rightly wait for the companion.)"""
        if heard:
            if self._link_lost_at is not None:
                gap_s, self._link_lost_at = now - self._last_heard_wall, None
                self._event("link_restored", endpoint=self.link.endpoint, silent_s=round(gap_s, 3))
            self._last_heard_wall = now
            return
        flying = self.phase in (Phase.FLYING, Phase.AT_GOAL, Phase.HOLDING)
        if flying and self._link_lost_at is None and now - self._last_heard_wall > self.config.link_silent_s:
            self._link_lost_at = now
            self._event("link_lost", endpoint=self.link.endpoint, phase=self.phase.value)

    # ----- camera loss (docs/faults.md) -----------------------------------------------------
    def _poll_timeout_s(self) -> float:
        """Wait for messages, but wake when a frame's camera message is overdue."""
        if not self._camera_less_frame():
            return 0.05
        return min(0.05, max(self._last_imu_wall + self.config.camera_grace_s - time.monotonic(), 0.0))

    def _camera_less_frame(self) -> bool:
        """Flying, and an unanswered IMU sample a whole frame newer than the last camera frame."""
        imu_ms, frame_ms = self._last_imu_ms, self._last_frame_ms
        return (
            self.phase in (Phase.FLYING, Phase.AT_GOAL, Phase.HOLDING)
            and imu_ms is not None
            and frame_ms is not None
            and imu_ms > self._answered_ms
            and imu_ms - frame_ms >= 1e3 * CAMERA_PERIOD_S - 1
        )

    def _camera_overdue(self, now: float) -> bool:
        """A camera-less frame whose camera message has not followed its IMU within the grace."""
        return self._camera_less_frame() and now - self._last_imu_wall >= self.config.camera_grace_s

    def _dead_reckoning_cycle(self, ekf_ms: float) -> None:
        """Answer the newest IMU sample with the EKF coasting on the IMU (its P grows, and so does
        the LQG-Obstacle); HOLDING once the camera has been gone for ``camera_timeout_s``."""
        gap_s = self.ekf.time_s - self._last_camera_s
        if self.phase != Phase.HOLDING and gap_s > self.config.camera_timeout_s:
            self.phase = Phase.HOLDING
            self._failsafe = CameraLossFailsafe(self._controller, self._failsafe_config, self._columns)
            self.log.failsafes += 1
            self._event(
                "failsafe",
                reason=f"{self._source} lost",
                after_s=round(gap_s, 3),
                action="hold, then descend",
                position_m=self.ekf.x[quad.P],
            )
        self._cycle(self._last_imu_ms, ekf_ms, dead_reckoning=True)

    def _refine_touchdown(self) -> None:
        """Landed where the failsafe put it, the camera back: the touchdown shared becomes the
        estimate now whenever that is surer (a smaller trace of the position covariance) than the
        IMU-coasted one the vehicle touched down with. Disarmed on the floor, it has not moved."""
        if self._touchdown is None:
            return
        now = self._position_estimate()
        if np.trace(now[1]) < np.trace(self._touchdown[1]):
            self._touchdown = now

    def _position_estimate(self) -> tuple[Array, Array]:
        """The estimate's position (m, world) and its covariance (m^2), copied."""
        return self.ekf.x[quad.P].copy(), self.ekf.P[quad.P, quad.P].copy()

    def _failsafe_input(self, failsafe: CameraLossFailsafe) -> Array:
        """The camera-loss failsafe's input; publish its descent, share its prediction, disarm when it
        asks."""
        ekf = self.ekf
        step = failsafe.step(ekf.x, ekf.P, ekf.time_s)
        if step.on_floor and self._touchdown is None:
            self._touchdown = self._position_estimate()
        self._share(step.target)  # None on the floor: where it touched down
        if step.fault is not None:
            self._fault("failsafe", step.fault, "hold")
        if step.descent_from_m is not None:
            self._event(
                "failsafe",
                reason=f"{self._source} lost",
                action="descend",
                position_m=self.ekf.x[quad.P],
                from_m=step.descent_from_m,
            )
        if step.disarm:
            self._disarm()
        return step.u

    def _disarm(self) -> None:
        """Ask to disarm on the floor (the failsafe asks again every ``disarm_retry_s`` until the
        vehicle accepts); LANDED when it does (``_on_command_result``)."""
        if self._command is None:
            self._send_command("disarm", DISARM_COMMAND)

    def _landed_and_disarmed(self) -> None:
        self.phase, self._failsafe = Phase.LANDED, None
        if self.status is not None:  # accepted: known before the next 1 Hz HEARTBEAT says so
            self.status = replace(self.status, armed=False)
        self._event(
            "failsafe",
            reason=f"{self._source} lost",
            action="landed and disarmed",
            mission_id=self.log.mission_id,
        )

    def _cycle(self, time_boot_ms: int, ekf_ms: float, dead_reckoning: bool = False) -> None:
        """One control cycle answering the frame at ``time_boot_ms`` (dead reckoning: a frame
        without a camera message, answered at its newest IMU sample)."""
        controller = self._controller
        if controller is None or self.phase in (Phase.IDLE, Phase.LANDED):
            return
        start = time.perf_counter()
        faults = self.faults.count
        u = self._input(controller, time_boot_ms)
        if self.faults.count == faults:
            self._recovered()
        cycle_ms = ekf_ms + 1e3 * (time.perf_counter() - start)
        self.stats.add(ekf_ms, cycle_ms)
        paused_before_ms, self._paused_ms = self._paused_ms, self.collector.paused_ms
        self._backlog, self._backlog_wall = self.link.poll(0.0), time.monotonic()
        if any(isinstance(item, self._frame_type) for item in self._backlog):
            if dead_reckoning:
                return  # the camera came after all: answer its frame instead
            # a newer frame is already here: this setpoint is stale, drop it; the companion's fault only
            # if it took longer than a frame since this one was received
            since_ms = 1e3 * (time.monotonic() - self._received_wall)
            late = since_ms > 1e3 * CAMERA_PERIOD_S
            if late:
                step = self._last_step
                # CPU time well short of the wall time: the loop was held off its core (preempted, the
                # hypervisor's steal) or waited for the interpreter's lock, rather than computing
                _log.info(
                    OVERRUN_LINE,
                    since_ms,
                    1e3 * (time.thread_time() - self._received_cpu_s),
                    ekf_ms,
                    step.relinearize_ms if step else 0.0,
                    step.select_ms if step else 0.0,
                    cycle_ms,
                    self.collector.paused_ms - paused_before_ms,
                )
            self.stats.overruns += late
            self.stats.bunched_frames += not late
            return
        if u is None:
            return  # not even a hold could be computed: send nothing (see _input)
        if self.phase == Phase.STARTING and self._command is not None:
            # OFFBOARD or arm under way (an ACK is a few ms): the frame is answered once it is in,
            # so a lock-step vehicle waits for it as it waited for a blocking command (the same
            # seed flies the same flight), and no setpoint ever answers an older frame
            return
        self.link.send_input(u, time_boot_ms, self.params.max_thrust_n)
        self._u = u
        self._answered_ms = max(self._answered_ms, time_boot_ms)
        self._last_send_wall = time.monotonic()
        self._frame_owed = False

    # ----- the fault boundary of a cycle (docs/safety.md, "Never die in flight") ---------------
    def _input(self, controller: LqgObstacleController, time_boot_ms: int) -> Array | None:
        """This cycle's input. If computing it raises, the mission controller's hold (its last good
        model) is flown instead, idle before take-off; if even the hold raises, None: nothing is
        sent, and should that last, the vehicle's offboard-loss failsafe takes over."""
        try:
            return self._phase_input(controller, time_boot_ms)
        except Exception as exc:  # any failure of a cycle ends in a hold, never in the loop's end
            return self._hold_input(controller, describe_fault(exc))

    def _phase_input(self, controller: LqgObstacleController, time_boot_ms: int) -> Array:
        if self.phase == Phase.STARTING:
            return self._start_sequence(time_boot_ms)
        if self.phase == Phase.HOLDING:
            self._last_step = None
            return self._failsafe_input(self._failsafe)
        return self._mission_input(controller)

    def _resting_input(self) -> Array:
        """Before the mission flies: motors idle on the floor, level at hover thrust in the air."""
        return np.zeros(quad.N_INPUT) if self._on_floor() else quad.hover_input(self.params)

    def _hold_input(self, controller: LqgObstacleController, reason: str) -> Array | None:
        if self.phase == Phase.STARTING:
            self._fault("cycle", reason, "idle")
            return self._resting_input()
        try:
            step = controller.hold(self.ekf.x, self.ekf.time_s, reason)
        except Exception as exc:  # a bug in the hold itself: send nothing rather than a guess
            self._fault("cycle", f"{reason}; then the hold: {describe_fault(exc)}", "nothing sent")
            return None
        self._last_step = step
        self._fault("cycle", reason, "hold")
        return step.u

    def _fault(self, stage: str, reason: str, action: str) -> None:
        """Count a failed cycle; log it and publish ``controller_fault`` when due (FaultLog)."""
        time_s, faults = self.ekf.time_s, self.faults
        if not faults.fault(f"{stage} {_kind_of(reason)}", time_s):
            return
        _log.warning(
            "companion: controller fault %d at t=%.3f s (%s): %s; %s",
            faults.count,
            time_s,
            stage,
            reason,
            action,
        )
        self._event(
            "controller_fault",
            log=False,
            stage=stage,
            reason=reason,
            action=action,
            count=faults.count,
            mission_id=self.log.mission_id,
            vehicle_time_s=round(time_s, 3),
        )

    def _recovered(self) -> None:
        """A cycle succeeded: end a fault episode, if one was under way (``controller_recovered``)."""
        episode = self.faults.recover(self.ekf.time_s)
        if episode is None:
            return
        cycles, after_s = episode
        _log.warning("companion: controller recovered after %d faulty cycles (%.3f s)", cycles, after_s)
        self._event(
            "controller_recovered",
            log=False,
            faulty_cycles=cycles,
            after_s=round(after_s, 3),
            count=self.faults.count,
            mission_id=self.log.mission_id,
            vehicle_time_s=round(self.ekf.time_s, 3),
        )

    def _loop_fault(self, exc: Exception) -> None:
        """An exception escaped an iteration (outside a cycle's input): count, log, publish."""
        reason = describe_fault(exc)
        if not self.loop_faults.fault(_kind_of(reason), time.monotonic()):
            return
        _log.warning("companion: loop fault %d: %s; continuing", self.loop_faults.count, reason)
        time_s = round(self.ekf.time_s, 3) if self.ekf is not None else None
        self._event(
            "controller_fault",
            log=False,
            stage="loop",
            reason=reason,
            action="continue",
            count=self.loop_faults.count,
            mission_id=self.log.mission_id,
            vehicle_time_s=time_s,
        )

    def _on_vehicle_clock_restart(self, reboot: VehicleReboot) -> None:
        """The vehicle's clock went back (a reboot) or jumped for good (the link restarted its
        stamps): the EKF restarts on the new time, the frame bookkeeping starts over, and an event
        says so. A rebooted autopilot is out of OFFBOARD; its HEARTBEATs end the flight (LANDED)."""
        time_s = reboot.time_usec * 1e-6
        self.ekf.restart_clock(time_s, f"vehicle clock {reboot.cause}")
        self._last_frame_ms = self._last_imu_ms = None
        self._answered_ms, self._last_camera_s = -1, time_s
        self._event(
            "vehicle_reboot", cause=reboot.cause, vehicle_time_s=round(time_s, 3), phase=self.phase.value
        )

    def _estimate(self, item: ImuMeasurement | CameraMeasurement | OdometryEstimate) -> None:
        """Feed a measurement to the EKF (the autopilot's estimate is adopted); an exception in it
        resets the filter (it stays finite)."""
        try:
            if isinstance(item, OdometryEstimate):
                self.ekf.adopt(item, self._u)
            else:
                self.ekf.process(item.time_s, *item.observation(), self._u)
        except Exception as exc:  # a bug in the filter must not cost the flight
            self.ekf.reset(f"exception in process: {describe_fault(exc)}")

    def _report_ekf_resets(self) -> None:
        """Log and publish (``ekf_reset``) the EKF's resets since the last call, when due."""
        for reset in self.ekf.take_resets():
            if self._ekf_resets.fault(f"{reset.group} {reset.cause}", reset.time_s):
                self._report_ekf_reset(reset)

    def _report_ekf_reset(self, reset: EkfReset) -> None:
        _log.warning("companion: %s (reset %d)", reset.describe(), self.ekf.counters.resets)
        self._event(
            "ekf_reset",
            log=False,
            group=reset.group,
            cause=reset.cause,
            gated_in_row=reset.gated_in_row,
            nis=round(reset.nis, 3),  # NaN (not computed) is published as null
            nis_mean=round(reset.nis_mean, 3),
            count=self.ekf.counters.resets,
            mission_id=self.log.mission_id,
            vehicle_time_s=round(reset.time_s, 3),
        )

    def _event(self, name: str, /, log: bool = True, **fields: Any) -> None:
        """Publish an event and, unless ``log`` is False (its caller wrote a better line), log it:
        one line with its fields, a warning for the events that mean trouble (WARNING_EVENTS).
        Failing to publish is logged, never raised (the cycle that reports it must go on)."""
        if log:
            level = logging.WARNING if name in WARNING_EVENTS else logging.INFO
            detail = ", ".join(f"{key}={_loggable(value)}" for key, value in fields.items())
            _log.log(level, "companion: %s: %s", name, detail)
        try:
            self.telemetry.event(name, **fields)
        except Exception as exc:  # Zenoh gone: the log line has been written
            _log.warning("companion: could not publish %s: %s", name, describe_fault(exc))

    # ----- the phases' inputs ------------------------------------------------------------------
    def _mission_input(self, controller: LqgObstacleController) -> Array:
        """The mission controller's input; AT_GOAL (and its event) once the goal is reached."""
        ekf = self.ekf
        self._touchdown = None  # flying the mission (again): no longer where a failsafe landed it
        step = self._last_step = controller.step(ekf.x, ekf.P, ekf.time_s, self.neighbours.snapshot())
        self._share(step.target, step.waiting)  # before the setpoint: the others plan the next frame with it
        if step.fault is not None:
            self._fault("controller", step.fault, "hold")
            return step.u
        if self.phase == Phase.FLYING and controller.at_goal(self.ekf.x, self.ekf.P):
            self.phase = Phase.AT_GOAL
            self.log.goal_time_s = self.ekf.time_s
            self._event(
                "goal_reached",
                mission_id=self.log.mission_id,
                vehicle_time_s=self.ekf.time_s,
                time_to_goal_s=self._time_to_goal(),
                position_m=self.ekf.x[quad.P],
            )
        return step.u

    def _share(self, target: Array | None, waiting: bool = False) -> None:
        """Publish this cycle's prediction for the other vehicles, before its setpoint (0.3-0.5 ms
        of its latency: in lock-step the fleet's next frame comes as soon as every setpoint is in,
        and each vehicle must plan it with the others' predictions of this one; sent after the
        setpoint they were a cycle late, and swap-4 end to end touched once in three flights).

        Toward ``target``: the one the mission's selection chose, or the camera failsafe's (its
        covariance grows as the EKF coasts). With none: on the floor after the failsafe landed it
        (motors idle, then disarmed, until a mission flies it again) the vehicle stays where it
        touched down, so it shares that (its estimate and covariance then, held for every time
        after: a parked vehicle for the others to go by; with the camera back, refined:
        :meth:`_refine_touchdown`), stamped now; nothing once it has been
        armed out of the companion's hands, or if it left its failsafe before touching down (a
        pilot may fly it: silent, a growing keep-out sphere to the others). A failure is logged,
        never raised (the others treat a vehicle gone quiet as a growing keep-out sphere)."""
        ekf, vehicle_id, controller = self.ekf, self.config.vehicle_id, self._controller
        try:
            if target is not None:
                shared = controller.shared_prediction(vehicle_id, ekf.x, ekf.P, target, ekf.time_s, waiting)
            elif self._touchdown is not None:
                shared = SharedPrediction.parked(
                    vehicle_id, ekf.time_s, controller.robot_radius_m, *self._touchdown
                )
            else:
                return
            self.predictions.share(shared.to_json())
        except Exception as exc:
            _log.warning("companion: could not share the prediction: %s", describe_fault(exc))

    def _start_sequence(self, time_boot_ms: int) -> Array:
        """Stream setpoints, then ask for OFFBOARD, then arm (the vehicle needs a live stream
        first): each command is sent without waiting, its ACK handled by ``_on_command_result``
        cycles later. The setpoints hold the vehicle where it is: idle on the floor, level at hover
        thrust in the air (a ``take_over_airborne`` mission); never zero thrust in the air."""
        idle = self._resting_input()
        self._frames_streamed += time_boot_ms > self._answered_ms  # count frames, not repeats
        if self._frames_streamed >= self.config.start_frames and self._command is None:
            dialect = self.link.dialect
            self._send_command(dialect.rate_mode, dialect.rate_mode_command)
        return idle

    def _send_command(self, name: str, command: tuple[float, ...]) -> None:
        """Send one of the start or landing commands; its result comes through ``poll``."""
        self._command = name
        self.link.start_command(int(command[0]), *command[1:])

    def _on_command_result(self, result: CommandResult) -> None:
        """The outcome of the command under way: OFFBOARD -> arm -> FLYING; disarm -> LANDED.
        A refusal or no answer is an event; the command is asked again when its phase next asks."""
        name, self._command = self._command, None
        if name is None:
            return  # not ours any more (the phase it was sent for has passed)
        if not result.accepted:
            fields = {"reason": result.describe()} if result.result is None else {"result": result.result}
            self._event("command_failed", command=name, **fields)
            if name != "disarm" and result.result is not None:
                self._frames_streamed = 0  # refused: stream again before asking again
            return
        if name == self.link.dialect.rate_mode and self.phase == Phase.STARTING:
            self._send_command("arm", ARM_COMMAND)
        elif name == "arm" and self.phase == Phase.STARTING:
            self._armed()
        elif name == "disarm" and self.phase == Phase.HOLDING:
            self._landed_and_disarmed()

    def _armed(self) -> None:
        self.phase, self._frame_owed = Phase.FLYING, True
        if self.status is not None:  # both ACKs accepted: known before the next 1 Hz HEARTBEAT says so
            self.status = replace(self.status, armed=True, mode=self.status.dialect.rate_mode)
        self.log.started_time_s = self.ekf.time_s
        self._event("armed", mission_id=self.log.mission_id)

    def _on_status(self, status: VehicleStatus) -> None:
        was = self.status
        self.status = status
        if status.armed and was is not None and was.armed and self.phase == Phase.LANDED:
            # armed out of the companion's hands (two HEARTBEATs in a row: one sent before the
            # disarm may come after its ACK): it may be flown off
            self._touchdown = None
        flying = self.phase in (Phase.FLYING, Phase.AT_GOAL, Phase.HOLDING)
        out_of_offboard = not status.armed or status.mode != status.dialect.rate_mode
        # HEARTBEATs carry no time: one sent before OFFBOARD + arm may arrive after them (a
        # reordering link), so the vehicle leaving OFFBOARD counts once two in a row say so.
        suspect, self._status_suspect = self._status_suspect, flying and out_of_offboard
        if flying and out_of_offboard and suspect:
            self.phase = Phase.LANDED
            self.log.failsafes += 1
            self._event(
                "failsafe",
                reason=f"vehicle in {status.mode}, armed={status.armed}",
                previous_mode=was.mode if was else None,
            )

    def _on_statustext(self, text: StatusText) -> None:
        self.log.status_texts.append(text.text)
        del self.log.status_texts[:-50]
        if "collision" in text.text.lower():
            self.log.collisions_reported += 1
        self._event("vehicle_text", severity=text.severity, text=text.text)

    def _time_to_goal(self) -> float | None:
        log = self.log
        if log.goal_time_s is None or log.started_time_s is None:
            return None
        return round(log.goal_time_s - log.started_time_s, 3)

    # ----- reporting ------------------------------------------------------------------------
    def _publish_state(self) -> None:
        if self.ekf is None:
            return
        x, step, controller = self.ekf.x, self._last_step, self._controller
        state: dict[str, Any] = {
            "schema_version": 1,
            "time": self.ekf.time_s,
            "phase": self.phase.value,
            "mode": self.status.mode if self.status else None,
            "armed": self.status.armed if self.status else None,
            "position_m": x[quad.P],
            "velocity_mps": x[quad.V],
            "yaw_rad": quad.yaw_of(x[quad.R]),
            "cov_trace": float(np.trace(self.ekf.position_cov())),
            "position_cov_m2": self.ekf.position_cov(),
            "cycle_ms": self.stats.last_ms,
            "cycle_ms_median": self.stats.percentile(50),
            "cycle_ms_p99": self.stats.percentile(99),
            "overruns": self.stats.overruns,
            "skipped_frames": self.stats.skipped_frames,
            "bunched_frames": self.stats.bunched_frames,
            "failsafes": self.log.failsafes,
            "controller_faults": self.faults.count,
            "ekf_resets": self.ekf.counters.resets,
            "collisions": self.log.collisions_reported,
            "goal_reached": self.log.goal_time_s is not None,
            "mission_id": self.log.mission_id,
            **_wind_fields(self.ekf),
        }
        if controller is not None:
            state["path_length_m"] = controller.path_length_m
            state["clearance_m"] = controller.clearance_m(x[quad.P], self.ekf.time_s)
        if step is not None:
            state.update(
                target_m=step.target,
                path_param_m=step.selection.path_param,
                target_safe=step.selection.safe,
                progress_m=step.progress_m,
                blocked_m=merged_intervals(step.selection.blocked),
            )
            if controller is not None:
                try:
                    state["prediction"] = _prediction_fields(
                        *controller.predicted(x, self.ekf.P, step.target)
                    )
                except NUMERICAL_ERRORS:  # the cycle reports its own fault: the sample goes without it
                    pass
        self.telemetry.state(state)

    def summary(self) -> dict[str, Any]:
        s = self.stats
        ekf = self.ekf
        return {
            "schema_version": 1,
            "phase": self.phase.value,
            "mission_id": self.log.mission_id,
            "goal_reached": self.log.goal_time_s is not None,
            "time_to_goal_s": self._time_to_goal(),
            "cycles": s.count,
            "cycle_ms_median": s.percentile(50),
            "cycle_ms_p99": s.percentile(99),
            "cycle_ms_max": s.max_ms,
            "ekf_ms_median": s.percentile(50, of_ekf=True),
            "overruns": s.overruns,
            "skipped_frames": s.skipped_frames,
            "bunched_frames": s.bunched_frames,
            "failsafes": self.log.failsafes,
            "controller_faults": self.faults.count,
            "controller_fault_episodes": self.faults.episodes,
            "loop_faults": self.loop_faults.count,
            "collisions_reported": self.log.collisions_reported,
            "missions_accepted": self.server.accepted,
            "missions_rejected": self.server.rejected,
            "ekf": asdict(ekf.counters) if ekf else None,
            "link": asdict(self.link.counters),
            "model_cache": self._controller.cache_stats() if self._controller else None,
            "scheduling": self.scheduling,
            "estimate": self._source,
            "autopilot": self.link.dialect.name,
            "collector": self.collector.summary(),
            "neighbours": {
                "heard": [n.vehicle for n in self.neighbours.snapshot()],
                "predictions_received": self.neighbours.received,
                "predictions_rejected": self.neighbours.rejected,
                "last_rejection": self.neighbours.last_problem,
            },
        }

    def close(self) -> None:
        self.session.close()  # first: no mission can be accepted (and prewarmed) after this
        self._prewarm.close()
        self.link.close()
        self.collector.remove()
        gc.unfreeze()  # what run() froze goes back to the collector (a daemon run in a test's process)
