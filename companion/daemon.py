"""The companion daemon: the vehicle link, Zenoh missions and telemetry, and the prewarm process
around the flight core (:mod:`companion.flight`), which flies the vehicle.

The daemon does the I/O and the wall clock: it polls the link, hands what came to the core, asks
the core for the input answering the newest frame and sends it, carries out the core's actions
(commands, events, shared predictions), accepts missions on the mission server's worker thread
(bounded: companion/acceptance.py; one at a time) and publishes
telemetry. One control cycle per camera frame (30 Hz): only the newest frame is acted on; frames
that queued up behind a slow cycle are skipped (counted), and a cycle still running when the next
frame arrives is an overrun: its setpoint, computed from data a frame old, is not sent (the
vehicle keeps the previous one). This works for both clocks: in real time the next frame comes
33 ms later; a lock-step vehicle waits for the answer. A frame whose camera message is late (by
``camera_grace_s`` of wall time after its IMU) is answered by dead reckoning.

Never die in flight (docs/safety.md): the core turns a failure of its cycle into a hold; the loop
catches whatever escapes an iteration (counted as ``loop_faults``, a ``controller_fault`` event of
stage ``loop``). No exception ends the loop but KeyboardInterrupt and SystemExit.
"""

from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

# the selection's compiled kernels, loaded (on a fresh install: compiled, seconds) before the daemon
# answers a mission, not while it accepts one; a ground station's `lqgo fly` does it once for all
# the companions it starts (companion/lqg/spheres.py)
import companion.lqg.spheres  # noqa: F401
from companion.acceptance import check_acceptance_budget
from companion.control.controller import LqgObstacleController, describe_fault
from companion.control.failsafe import clear_columns
from companion.control.link_shaping import HeardPredictions
from companion.control.prewarm import PrewarmWorker
from companion.control.quadrotor_lqg import Key
from companion.cycles import CycleStats, Overrun
from companion.daemon_config import CompanionConfig
from companion.flight.actions import Action, Command, Event, Share
from companion.flight.config import CAMERA_PERIOD_S
from companion.flight.core import FlightCore
from companion.flight.phases import Phase
from companion.flight.records import AcceptedMission, FaultLog
from companion.flight.report import flight_summary, state_sample
from companion.jsonsafe import dumps, printable
from companion.link import CommandResult, VehicleLink
from companion.models import quadrotor as quad
from companion.scheduling import CollectorPauses, enter_realtime, freeze_long_lived, promote_loop
from mission.schema import Mission, MissionError
from mission.world import world_problems
from mission.zenoh_config import WARNING_EVENTS
from mission.zenoh_io import MissionServer, PredictionExchange, TelemetryPublisher, open_session

# the flight's milestones a ground station is told of as STATUSTEXT, beside WARNING_EVENTS
GROUND_STATION_EVENTS = frozenset({"autopilot", "armed", "goal_reached", "camera_restored", "link_restored"})
REALTIME_SWITCH_INTERVAL_S = 0.001  # sys.setswitchinterval under --realtime-priority (Python's: 5 ms)
_LOOP_FAULT_PAUSE_S = 0.01  # after an exception escaped an iteration: no busy loop if it repeats
_REPEAT_ANSWER_S = 0.5  # wall time after which a waiting vehicle's current frame is answered again
_log = logging.getLogger(__name__)  # WARNING and above reach stderr even unconfigured


def _loggable(value: Any) -> str:
    """A field for a log line: arrays and floats rounded, text as it is."""
    if isinstance(value, (np.ndarray, list, tuple)):
        return str(np.round(np.asarray(value, dtype=float), 3).tolist())
    if isinstance(value, float):
        return f"{value:.3f}"
    return printable(str(value))


def _mav_state(phase: Phase) -> int:
    """The companion's HEARTBEAT system_status in ``phase``."""
    if phase is Phase.HOLDING:
        return mavlink2.MAV_STATE_CRITICAL
    return mavlink2.MAV_STATE_ACTIVE if phase.airborne else mavlink2.MAV_STATE_STANDBY


class AutopilotMismatch(RuntimeError):
    """The vehicle's autopilot is not the one the companion was told to expect."""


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
        self.core = FlightCore(config.flight, self.params)
        self._frame_type = config.flight.frame_type
        link = replace(config.link, estimate=config.estimate, imu_rate_hz=self.params.imu_rate_hz)
        self.link = VehicleLink(link)
        self.session = open_session(config.zenoh)
        self.telemetry = TelemetryPublisher(self.session, config.vehicle_id)
        # the other vehicles' predictions (neighbours.py), shaped if asked (_deliver_shaped), and this
        # one's shared every cycle
        shaped = config.prediction_link.shaped
        self._heard = HeardPredictions(config.prediction_link, config.vehicle_id) if shaped else None
        on_prediction = self._heard.hear if self._heard is not None else self.core.neighbours.offer
        self.predictions = PredictionExchange(self.session, config.vehicle_id, on_prediction)
        self._lock = threading.Lock()  # _pending and the known world, between the loop and acceptance
        # one acceptance at a time, check to act: the world a mission is checked against is the one it
        # replaces (--world-from-mission), and _pending and the prewarm belong to the same mission
        self._accepting = threading.Lock()
        # the newest accepted mission (its controller and descent columns: failsafe.clear_columns),
        # computed when it is accepted, never in the control cycle
        self._pending: AcceptedMission | None = None
        self.server = MissionServer(
            self.session,
            config.vehicle_id,
            self._accept,
            self._current,
            self.telemetry,
            operator_only=config.zenoh.operator_only_uploads(config.vehicle_id),
        )
        self.stats = CycleStats()
        self.loop_faults = FaultLog(config.fault_report_s)  # exceptions that escaped an iteration (wall s)
        self._paused_ms = 0.0  # the garbage collector's pauses until the last cycle (CollectorPauses)
        self._backlog: list = []  # received while finishing a cycle, processed next
        self._last_send_wall = 0.0
        self._next_telemetry = 0.0
        self._last_imu_wall = 0.0
        self._last_heard_wall = time.monotonic()  # when the vehicle last sent anything (wall s)
        self._received_wall = 0.0  # when the items the loop is working on were received (wall s)
        self._received_cpu_s = 0.0  # the loop thread's CPU time then (s)
        self._backlog_wall = 0.0  # when the backlog was received
        self._link_lost_at: float | None = None  # set while the vehicle is silent (link_lost)
        # the thrust (N) a setpoint's 1.0 stands for: the model's maximum, or where the autopilot's own
        # hover thrust parameter puts the model's hover (MPC_THR_HOVER, MOT_THST_HOVER)
        self._wire_max_thrust_n = self.params.max_thrust_n

    # ----- missions (called on the mission server's worker thread) ---------------------------
    def _accept(self, mission: Mission) -> None:
        """Check a mission's cost (companion/acceptance.py) and that it keeps the vehicle's world,
        then build its controller (its first model and gains: one that cannot be controlled is
        refused here) and descent columns and start its prewarm; the loop takes it. One acceptance
        at a time, from check to act. Raises MissionError, with every reason, for a mission too
        costly to accept or whose world does not keep the known one."""
        with self._accepting:
            check_acceptance_budget(mission, self.core.failsafe_config.search_step_m)
            with self._lock:
                known = self._known_world
            problems = [] if known is None else world_problems(known, mission.world)
            if problems:
                raise MissionError(problems)
            controller = LqgObstacleController(mission, self.params, self.config.controller, self._yaw_rad())
            columns = clear_columns(controller, self.core.failsafe_config)
            accepted = AcceptedMission(controller, columns, self._start_prewarm(controller), time.monotonic())
            with self._lock:
                self._pending = accepted
                if self.config.world_from_mission:
                    self._known_world = mission.world  # it keeps the one before: the map only grows

    def _current(self) -> Mission | None:
        """The newest accepted mission (about to fly, or flying)."""
        with self._lock:
            controller = self._pending.controller if self._pending else self.core.controller
        return controller.mission if controller else None

    def _take_pending(self) -> None:
        """Hand the newest accepted mission to the core, which starts it when it is safe to."""
        with self._lock:
            pending = self._pending
        if self.core.take_pending(pending, time.monotonic()):
            with self._lock:
                if self._pending is pending:
                    self._pending = None

    def _start_prewarm(self, controller: LqgObstacleController) -> tuple[Key, ...]:
        """Build the models along the accepted mission's path (at the estimate's heading) in the
        prewarm process, ahead of the vehicle: no cache miss in flight (docs/benchmarks.md). The cells
        of the mission accepted before that are not built yet are dropped (a mission that waits,
        queued, takes the prewarm from the one flying, which has been building its cells since it was
        accepted). A failure here only loses the head start: the cycle builds what it needs. The
        cells of the path's first stretch (``CompanionConfig.warm_cells``), queued first."""
        try:
            cells = controller.cells_along_path(self._yaw_rad())
            queued = self._prewarm.start(controller, cells)
        except Exception as exc:  # only a lost head start: the cycle builds what it needs
            _log.warning("companion: prewarm not started: %s", describe_fault(exc))
            return ()
        _log.info("companion: prewarming %d models along %s", queued, controller.mission.name or "the path")
        return tuple(cells[: min(queued, self.config.warm_cells)])

    def _yaw_rad(self) -> float:
        """The estimate's heading (rad, counter-clockwise from east), 0 before there is one."""
        ekf = self.core.ekf
        yaw_rad = quad.yaw_of(ekf.x[quad.R]) if ekf is not None else 0.0
        return yaw_rad if math.isfinite(yaw_rad) else 0.0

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
        values = self.link.read_params((dialect.hover_thrust_param, *dialect.failsafe_params))
        hover = values.get(dialect.hover_thrust_param)
        if hover is not None and 0.05 <= hover <= 0.95:
            # the autopilot's hover thrust (0..1) is where the companion's model hovers: its thrust scale
            self._wire_max_thrust_n = self.params.hover_thrust_n / hover
        self._event(
            "autopilot",
            name=dialect.name,
            rate_mode=dialect.rate_mode,
            params_set="; ".join(changed),
            hover_thrust=hover,
            thrust_scale=round(self.params.max_thrust_n / self._wire_max_thrust_n, 4),
        )
        if dialect.describe_loss is not None:
            on_loss, risky = dialect.describe_loss(values)
            fields = {name: values.get(name) for name in dialect.failsafe_params}
            level = logging.WARNING if risky else logging.INFO
            self._publish_event(
                Event(
                    "failsafe_settings", dict(on_companion_loss=on_loss, risky=risky, **fields), None, level
                )
            )

    # ----- the loop -------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> dict[str, Any]:
        streams = self.link.connect(self.config.connect_timeout_s)
        self._prepare_autopilot()
        self.core.start(streams)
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
                Path(self.config.summary_path).write_text(dumps(summary, indent=2))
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
        core = self.core
        timeout_s = 0.0 if self._backlog else self._poll_timeout_s()
        backlog, backlog_wall = self._backlog, self._backlog_wall
        stale = self.link.counters.stale
        items, self._backlog = backlog + self.link.poll(timeout_s), []
        # when what the loop works on was received: a backlog at the end of the last cycle's poll,
        # else now, when the poll returned with it (not before the poll's wait for it)
        self._received_wall = backlog_wall if backlog else time.monotonic()
        self._received_cpu_s = time.thread_time()  # the loop's own CPU time from here (overrun lines)
        self._watch_link(bool(items), time.monotonic())
        ekf_start = time.perf_counter()
        imu_ms = core.last_imu_ms
        newest, skipped = core.receive(items)
        ekf_ms = 1e3 * (time.perf_counter() - ekf_start)
        self._deliver_shaped()
        self.stats.skipped_frames += skipped
        if core.last_imu_ms != imu_ms:  # an IMU sample came (the core keeps the newest's time)
            self._last_imu_wall = time.monotonic()
        self._carry_out(core.take_actions())
        self._take_pending()
        self._carry_out(core.take_actions())
        now = time.monotonic()
        if newest is not None:
            self._cycle(ekf_ms)
        elif core.last_frame_ms is not None and (
            core.owes_answer()
            or (core.phase is Phase.STARTING and now - self._last_send_wall > _REPEAT_ANSWER_S)
        ):
            # A lock-step vehicle holds time until a setpoint answers its current frame (and the
            # frame the arming ACK came in is owed an answer once FLYING).
            self._cycle(ekf_ms)
        elif self._camera_overdue(now):
            self._cycle(ekf_ms, dead_reckoning=True)
        elif self.link.counters.stale > stale:
            self._answer_again(now)
        if now >= self._next_telemetry:
            self._next_telemetry = now + 1.0 / self.config.telemetry_hz
            self.link.state = _mav_state(core.phase)  # the companion's HEARTBEAT says what it does
            self.link.own_params.show_p_bar(core.controller.mission.p_bar if core.controller else None)
            self._publish_state()
            core.share_parked()  # landed (or starting again from there): at the telemetry's rate
            self._carry_out(core.take_actions())

    def _cycle(self, ekf_ms: float, dead_reckoning: bool = False) -> None:
        """One control cycle answering the newest frame (dead reckoning: a frame without a camera
        message, answered at its newest IMU sample): the core's input, timed, sent unless a newer
        frame has come meanwhile."""
        core = self.core
        time_boot_ms = core.frame_ms(dead_reckoning)
        start = time.perf_counter()
        u = core.input(dead_reckoning)
        self._carry_out(core.take_actions())  # the shared prediction before the setpoint, commands, events
        cycle_ms = ekf_ms + 1e3 * (time.perf_counter() - start)
        if core.controller is None:
            if u is not None:  # a mission waits for the estimate to settle: frames answered at rest
                self._send(u, time_boot_ms)
            return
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
                self._log_overrun(since_ms, ekf_ms, cycle_ms, paused_before_ms)
            self.stats.overruns += late
            self.stats.bunched_frames += not late
            return
        if u is not None:
            self._send(u, time_boot_ms)

    def _answer_again(self, now: float) -> None:
        """The vehicle repeated a frame already answered (its stamps stale): a lock-step vehicle
        does so while no answer reached it, so the setpoint was the datagram lost. The same
        setpoint again, at most once a frame period (a real-time vehicle's odd repeat costs one)."""
        core = self.core
        if core.last_frame_ms is None or core.answered_ms < core.last_frame_ms:
            return
        if now - self._last_send_wall < CAMERA_PERIOD_S:
            return
        self.stats.frames_answered_again += 1
        self._send(core.u, core.answered_ms)

    def _send(self, u: np.ndarray, time_boot_ms: int) -> None:
        self.link.send_input(u, time_boot_ms, self._wire_max_thrust_n)
        self.core.answered(u, time_boot_ms)
        self._last_send_wall = time.monotonic()

    def _log_overrun(self, since_ms: float, ekf_ms: float, cycle_ms: float, paused_before_ms: float) -> None:
        """An overrun, logged and kept for the summary (``companion.cycles``). CPU time well short
        of the wall time: the loop was held off its core (preempted, the hypervisor's steal) or
        waited for the interpreter's lock, rather than computing."""
        step = self.core.last_step
        overrun = Overrun(
            time=time.time(),
            late_ms=since_ms,
            computing_ms=1e3 * (time.thread_time() - self._received_cpu_s),
            ekf_ms=ekf_ms,
            relinearize_ms=step.relinearize_ms if step else 0.0,
            select_ms=step.select_ms if step else 0.0,
            cycle_ms=cycle_ms,
            gc_ms=self.collector.paused_ms - paused_before_ms,
        )
        self.stats.overrun_log.append(overrun)
        _log.info("%s", overrun.line())

    def _carry_out(self, actions: list[Action]) -> None:
        """The core's actions, in order: commands to the vehicle, shared predictions, events."""
        for action in actions:
            if isinstance(action, Command):
                self._command(action)
            elif isinstance(action, Share):
                self._share(action)
            elif isinstance(action, Event):
                self._publish_event(action)

    def _command(self, command: Command) -> None:
        """Send a command; one the link cannot send is answered at once as unanswered (the core
        asks again when its phase next asks), never raised into the cycle."""
        number = int(command.command[0])
        try:
            self.link.start_command(number, *command.command[1:])
        except Exception as exc:
            _log.warning("companion: could not send %s: %s", command.name, describe_fault(exc))
            self.core.receive([CommandResult(number, None)])

    def _share(self, share: Share) -> None:
        """Publish the prediction; a failure is logged, never raised (the others treat a vehicle
        gone quiet as a growing keep-out sphere)."""
        try:
            self.predictions.share(share.prediction.to_json())
        except Exception as exc:
            _log.warning("companion: could not share the prediction: %s", describe_fault(exc))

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
        airborne = self.core.phase.airborne
        if (
            airborne
            and self._link_lost_at is None
            and now - self._last_heard_wall > self.config.link_silent_s
        ):
            self._link_lost_at = now
            self._event("link_lost", endpoint=self.link.endpoint, phase=self.core.phase.value)

    # ----- the other vehicles' predictions, shaped (--delay-ms, --loss) --------------------------
    def _deliver_shaped(self) -> None:
        """The predictions heard since the last iteration put on their way at the vehicle's clock
        (or lost), and those due by it handed to the neighbours (``companion.control.link_shaping``)."""
        if self._heard is None:
            return
        ekf = self.core.ekf
        for delivery in self._heard.deliver(None if ekf is None else ekf.time_s):
            self.core.neighbours.offer(delivery.payload, delivery.sender)

    # ----- camera loss (docs/faults.md) -----------------------------------------------------
    def _poll_timeout_s(self) -> float:
        """Wait for messages, but wake when a frame's camera message is overdue."""
        if not self.core.camera_less_frame():
            return 0.05
        return min(0.05, max(self._last_imu_wall + self.config.camera_grace_s - time.monotonic(), 0.0))

    def _camera_overdue(self, now: float) -> bool:
        """A camera-less frame whose camera message has not followed its IMU within the grace."""
        return self.core.camera_less_frame() and now - self._last_imu_wall >= self.config.camera_grace_s

    # ----- reporting ------------------------------------------------------------------------
    def _event(self, name: str, /, **fields: Any) -> None:
        self._publish_event(Event(name, fields))

    def _publish_event(self, event: Event) -> None:
        """Publish an event and log it: its own line if it has one, else one line with its fields (a
        warning for the events that mean trouble, WARNING_EVENTS). Failing to publish is logged,
        never raised (the cycle that reports it must go on)."""
        if event.line is not None:
            _log.log(event.level, "%s", printable(event.line))
        else:
            level = logging.WARNING if event.name in WARNING_EVENTS else event.level
            detail = ", ".join(f"{key}={_loggable(value)}" for key, value in event.fields.items())
            _log.log(level, "companion: %s: %s", event.name, detail)
        self._tell_ground_station(event)
        try:
            self.telemetry.event(event.name, **event.fields)
        except Exception as exc:  # Zenoh gone: the log line has been written
            _log.warning("companion: could not publish %s: %s", event.name, describe_fault(exc))

    def _tell_ground_station(self, event: Event) -> None:
        """What a ground station beside the companion sees of it on the MAVLink link (the autopilot
        routes it): the events that mean trouble, and the flight's milestones, as STATUSTEXT
        ("lqgo NAME: detail", at most two a second; its state is in its HEARTBEAT: _mav_state).
        Never raises."""
        try:
            warning = event.name in WARNING_EVENTS
            if not (warning or event.name in GROUND_STATION_EVENTS) or event.name == "vehicle_text":
                return  # (the vehicle's own texts reach the ground station from the vehicle)
            fields = event.fields
            detail = fields.get("reason") or fields.get("action") or fields.get("mission_id") or ""
            severity = mavlink2.MAV_SEVERITY_WARNING if warning else mavlink2.MAV_SEVERITY_INFO
            self.link.send_statustext(severity, printable(f"lqgo {event.name}: {detail}"))
        except Exception as exc:
            _log.warning("companion: could not tell the ground station: %s", describe_fault(exc))

    def _loop_fault(self, exc: Exception) -> None:
        """An exception escaped an iteration (outside a cycle's input): count, log, publish."""
        reason = describe_fault(exc)
        if not self.loop_faults.fault(reason.split(":", 1)[0], time.monotonic()):
            return
        ekf = self.core.ekf
        self._publish_event(
            Event(
                "controller_fault",
                dict(
                    stage="loop",
                    reason=reason,
                    action="continue",
                    count=self.loop_faults.count,
                    mission_id=self.core.log.mission_id,
                    vehicle_time_s=round(ekf.time_s, 3) if ekf is not None else None,
                ),
                f"companion: loop fault {self.loop_faults.count}: {reason}; continuing",
                logging.WARNING,
            )
        )

    def _publish_state(self) -> None:
        if self.core.ekf is None:
            return
        s = self.stats
        state = state_sample(self.core)
        state.update(
            cycle_ms=s.last_ms,
            cycle_ms_median=s.percentile(50),
            cycle_ms_p99=s.percentile(99),
            overruns=s.overruns,
            skipped_frames=s.skipped_frames,
            bunched_frames=s.bunched_frames,
        )
        self.telemetry.state(state)

    def summary(self) -> dict[str, Any]:
        s = self.stats
        return {
            "schema_version": 1,
            **flight_summary(self.core),
            "cycles": s.count,
            "cycle_ms_median": s.percentile(50),
            "cycle_ms_p99": s.percentile(99),
            "cycle_ms_max": s.max_ms,
            "ekf_ms_median": s.percentile(50, of_ekf=True),
            "overruns": s.overruns,
            "overrun_log": [o.record() for o in s.overrun_log],  # the newest OVERRUN_LOG_SIZE
            "skipped_frames": s.skipped_frames,
            "bunched_frames": s.bunched_frames,
            "frames_answered_again": s.frames_answered_again,
            "loop_faults": self.loop_faults.count,
            "missions_accepted": self.server.accepted,
            "missions_rejected": self.server.rejected,
            # turned away unread: over a rate limit (uploads, current-mission queries), or while 4 waited
            "missions_rate_limited": self.server.rate_limited,
            "missions_busy": self.server.busy,
            "link": asdict(self.link.counters),
            # --delay-ms / --loss: the shaping and what it did to the predictions heard (None: unshaped)
            "prediction_link": None
            if self._heard is None
            else {**self._heard.inbox.shaping.to_dict(), **self._heard.inbox.counts()},
            "scheduling": self.scheduling,
            "autopilot": self.link.dialect.name,
            "collector": self.collector.summary(),
        }

    def close(self) -> None:
        """Let go of everything, each part even if one before it fails (logged): the prewarm process
        first (no later mission is prewarmed, and the one child the interpreter's exit would wait
        for is gone, in bounded time: PrewarmWorker.close), then the mission server (its worker
        done), the Zenoh session, the link's socket and tlog, the collector's hooks."""
        for name, step in (
            ("prewarm", self._prewarm.close),
            ("mission server", self.server.close),
            ("Zenoh session", self.session.close),
            ("link", self.link.close),
            ("collector", self.collector.remove),
            ("collector", gc.unfreeze),  # what run() froze goes back to it (a daemon in a test's process)
        ):
            try:
                step()
            except Exception as exc:  # the rest is let go all the same
                _log.warning("companion: closing the %s failed: %s", name, describe_fault(exc))
