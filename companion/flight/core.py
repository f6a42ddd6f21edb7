"""The flight core (:mod:`companion.flight`): one vehicle's phases, estimate and control cycle.

A runner feeds it what the vehicle sends (:meth:`FlightCore.receive`), hands it accepted missions
(:meth:`FlightCore.take_pending`), asks it for the input that answers a frame
(:meth:`FlightCore.input`) and tells it what was sent (:meth:`FlightCore.answered`); every command,
event and shared prediction comes out of :meth:`FlightCore.take_actions`, in order. Time is the
vehicle's throughout (the measurements' stamps); the runner owns the wall clock, the sockets and
the cycle's timing.

Flight sequence: an accepted mission -> stream setpoints -> OFFBOARD -> arm -> fly the guiding
path -> hover at the goal (``goal_reached``). A mission waits (``mission_queued``, re-checked
every cycle) unless the vehicle is known to be on the floor and disarmed, or it says
``take_over_airborne``. No camera frame for ``camera_timeout_s``: the camera-loss failsafe
(:mod:`companion.control.failsafe`) holds, then descends and disarms (docs/faults.md).

Never die in flight (docs/safety.md): the controller turns a numerical failure of its own cycle
into a hold flown with its last good model; :meth:`FlightCore.input` turns any other exception
into that hold too (idle before take-off). Every fault is counted (``controller_faults``) and
reported as a ``controller_fault`` event, and ``controller_recovered`` follows the first cycle
that succeeds. The EKF never holds a non-finite estimate; each reset is an ``ekf_reset`` event.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import ControlStep, LqgObstacleController, describe_fault
from companion.control.failsafe import CameraLossFailsafe, DescentColumns
from companion.control.neighbours import NeighbourTable
from companion.estimation.ekf import EKF, noise_scale_for
from companion.estimation.mismatch import MismatchMonitor
from companion.flight.actions import Action, Command, Event, Share
from companion.flight.config import BOOTING, CAMERA_PERIOD_S, RETRY_AFTER_S, FlightConfig
from companion.flight.estimate import Observation, feed, observation
from companion.flight.faults import FaultReports
from companion.flight.floor import Landed
from companion.flight.phases import TRANSITIONS, IllegalTransition, Phase
from companion.flight.queue import MissionQueue
from companion.flight.records import AcceptedMission, FaultLog, FlightLog
from companion.flight.sharing import Touchdown, position_estimate, prediction_to_share, refined_touchdown
from companion.flight.start import start_estimate
from companion.flight.watch import EstimateWatch
from companion.mavlink.autopilots import ARM_COMMAND, DISARM_COMMAND, PX4, AutopilotDialect
from companion.mavlink.measurements import (
    CameraMeasurement,
    CommandResult,
    ImuMeasurement,
    Item,
    LandedState,
    StatusText,
    Streams,
    VehicleReboot,
    VehicleStatus,
)
from companion.mavlink.odometry import OdometryEstimate
from companion.mavlink.setpoint import answer_ms
from companion.models import quadrotor as quad
from mission.schema import Mission

Array = NDArray[np.float64]
Frame = CameraMeasurement | OdometryEstimate


class FlightCore:
    """One vehicle's flight, socket-free (module docstring). ``start(streams)`` first."""

    def __init__(self, config: FlightConfig, params: quad.QuadrotorParams) -> None:
        self.config, self.params = config, params
        self.dialect: AutopilotDialect = PX4  # the vehicle's, from its first HEARTBEAT (start)
        self.failsafe_config = config.failsafe
        # the others' predictions (neighbours.py)
        self.neighbours = NeighbourTable(config.vehicle_id, config.controller.neighbours)
        self.phase = Phase.IDLE
        self.log = FlightLog()
        self._reports = FaultReports(config.fault_report_s)
        self.ekf: EKF | None = None
        self.status: VehicleStatus | None = None
        self.landed_state: int | None = None  # EXTENDED_SYS_STATE's, where the autopilot sends it
        self.controller: LqgObstacleController | None = None
        self.columns: DescentColumns | None = None
        self.last_step: ControlStep | None = None
        self.u = np.zeros(quad.N_INPUT)  # the input in force (what the vehicle was last sent)
        self.last_frame_ms: int | None = None  # vehicle time of the newest frame
        self.last_imu_ms: int | None = None  # vehicle time of the newest IMU sample (rounded up)
        self.answered_ms = -1  # vehicle time of the newest frame a setpoint answered
        self.last_camera_s = 0.0  # vehicle time of the newest frame (s)
        self.frame_owed = False  # armed while the current frame was held back: answer it
        self.command: str | None = None  # the command under way ("OFFBOARD", "arm", "disarm", ...)
        self._frames_streamed = 0
        self._failsafe: CameraLossFailsafe | None = None  # flying while HOLDING (camera lost)
        # where the failsafe touched down (position m, its covariance m^2), shared while it sits there
        self._touchdown: Touchdown | None = None
        self._status_suspect = False  # the last HEARTBEAT said not OFFBOARD/armed while flying
        self._queue = MissionQueue()  # a mission waiting to start
        self._actions: list[Action] = []
        self._retry_at_s = -float("inf")  # a refused start command is asked again from this vehicle time
        self._reset_counter: int | None = None  # the autopilot's estimator resets (ODOMETRY)
        self._watch = EstimateWatch()
        self.altimeter_offset_m = 0.0  # what the altimeter reads on the floor (start; altimeter.py)

    @property
    def faults(self) -> FaultLog:
        """Cycles flown as a hold because they failed."""
        return self._reports.faults

    @property
    def mismatch(self) -> MismatchMonitor:
        """The airframe file against the disturbance estimate (model_mismatch)."""
        return self._watch.mismatch

    # ----- the runner's side ------------------------------------------------------------------
    def take_actions(self) -> list[Action]:
        """The commands, events and predictions since the last call, in the order they arose."""
        actions, self._actions = self._actions, []
        return actions

    def start(self, streams: Streams) -> None:
        """The filter at the first frame: at the camera's fix, or the autopilot's estimate
        (:mod:`companion.flight.start`)."""
        self.status, self.dialect = streams.status, streams.status.dialect
        begun = start_estimate(streams, self.config, self.params)
        self.ekf, self.params = begun.ekf, begun.params
        if begun.altimeter_offset_m is not None:
            self.altimeter_offset_m = begun.altimeter_offset_m
        self._actions += begun.events
        frame = streams.odometry or streams.camera
        self.last_frame_ms, self.last_camera_s = frame.time_boot_ms, frame.time_s

    def receive(self, items: list[Item]) -> tuple[Frame | None, int]:
        """Take what the link delivered, in order: the newest frame not yet answered (None: none,
        or one from before a reboot), and how many frames it superseded."""
        newest: Frame | None = None
        skipped = 0
        frame_type = self.config.frame_type
        for item in items:
            if isinstance(item, (ImuMeasurement, CameraMeasurement, OdometryEstimate)):
                if not isinstance(item, (ImuMeasurement, frame_type)):
                    continue  # the other source's frames (a LANDING_TARGET while flying on ODOMETRY)
                self._estimate(item)
                stamp_ms = answer_ms(item.time_usec)
                if isinstance(item, ImuMeasurement):
                    self.last_imu_ms = stamp_ms
                elif stamp_ms > self.answered_ms:  # else answered by dead reckoning (the camera came late)
                    skipped += newest is not None
                    newest = item
            elif isinstance(item, VehicleStatus):
                self._on_status(item)
            elif isinstance(item, LandedState):
                self.landed_state = item.landed_state
            elif isinstance(item, StatusText):
                self._on_statustext(item)
            elif isinstance(item, CommandResult):
                self._on_command_result(item)
            elif isinstance(item, VehicleReboot):
                self._on_vehicle_clock_restart(item)
                newest = None  # a frame before it is on the old clock
        self._actions += self._reports.ekf_resets(self.ekf, self.log.mission_id)
        if newest is not None:
            self._frame_arrived(newest)
        return newest, skipped

    def owes_answer(self) -> bool:
        """A lock-step vehicle holds its time until a setpoint answers its current frame: while
        starting (a mission waits or its commands are under way), and the frame the arming ACK
        came in, once FLYING."""
        waiting = self.phase == Phase.STARTING or self.frame_owed or self._answers_at_rest()
        return waiting and self.last_frame_ms is not None and self.answered_ms < self.last_frame_ms

    def camera_less_frame(self) -> bool:
        """Flying (or answering at rest), and an unanswered IMU sample a whole frame newer than the
        last camera frame."""
        imu_ms, frame_ms = self.last_imu_ms, self.last_frame_ms
        return (
            (self.phase.airborne or self._answers_at_rest())
            and imu_ms is not None
            and frame_ms is not None
            and imu_ms > self.answered_ms
            and imu_ms - frame_ms >= 1e3 * CAMERA_PERIOD_S - 1
        )

    def input(self, dead_reckoning: bool = False) -> Array | None:
        """The input answering the newest frame (dead reckoning: the newest IMU sample, the camera
        late), after the phase's logic; None: send nothing (no phase commands one, a start command
        under way, or not even a hold could be computed: the vehicle's own failsafe then)."""
        if dead_reckoning:
            self._camera_gap()
        if self.controller is None or self.phase.waiting:
            return self._settling_input()
        faults = self.faults.count
        u = self._guarded_input(self.controller)
        if self.faults.count == faults:
            self._recovered()
        if self.phase == Phase.STARTING and self.command is not None:
            # OFFBOARD or arm under way (an ACK is a few ms): the frame is answered once it is in,
            # so a lock-step vehicle waits for it and no setpoint ever answers an older frame
            return None
        return u

    def frame_ms(self, dead_reckoning: bool = False) -> int:
        """The vehicle time (ms) a setpoint of this cycle answers."""
        return self.last_imu_ms if dead_reckoning else self.last_frame_ms

    def answered(self, u: Array, time_boot_ms: int) -> None:
        """The runner sent ``u`` answering the frame at ``time_boot_ms``."""
        self.u = u
        self.answered_ms = max(self.answered_ms, time_boot_ms)
        self.frame_owed = False

    def share_parked(self) -> None:
        """Landed (or starting again from there): share where it sits (the runner calls this at its
        telemetry's rate)."""
        if self.phase != Phase.HOLDING and self.status is not None and not self.status.armed:
            self._share(None)

    # ----- missions -----------------------------------------------------------------------------
    def take_pending(self, pending: AcceptedMission | None, now_s: float) -> bool:
        """Start (or swap in) ``pending`` when it is safe to: never while HOLDING (the failsafe
        flies the old world's fallback and descent; the mission waits until the camera is back or
        the vehicle has landed), and from the floor only with the vehicle known to be on the floor
        and disarmed, unless the upload says ``take_over_airborne`` (docs/safety.md). A mission that
        has to wait is queued (a ``mission_queued`` event per reason) and re-checked every cycle;
        it is dropped (``mission_dropped``) once it has waited QUEUE_EXPIRY_S, or if someone else
        arms the vehicle meanwhile (a pilot took it: the mission must not fly the moment they
        disarm). True if it was taken or dropped (the runner lets go of it). ``now_s``: the
        runner's clock, for a hover's warm wait."""
        if pending is None or self.ekf is None:
            return False
        controller, columns = pending.controller, pending.columns
        dropped = self._drop_reason(controller.mission)
        if dropped is not None:
            self._event("mission_dropped", mission_id=controller.mission.mission_id, reason=dropped)
            self._queue.clear()
            return True
        if self.phase == Phase.AT_GOAL and not pending.warm(now_s, self.config.warm_wait_s):
            return False  # hovering: the next mission starts once its first models are built, not before
        wait = self.start_blocked(controller.mission)
        if wait is not None:
            self._wait(controller.mission, wait)
            return False
        ekf, noise_scale = self.ekf, noise_scale_for(controller.mission.noise_scale)
        if ekf.noise_scale != noise_scale:
            # retuned to the mission's noise, built before anything is committed: a failure leaves
            # the mission pending
            ekf = EKF(ekf.x, ekf.P, ekf.time_s, self.params, noise_scale, ekf.config)
        self.controller, self.columns, self.ekf = controller, columns, ekf
        self._queue.clear()
        self.log.mission_id = controller.mission.mission_id
        self.log.goal_time_s = None
        if self.phase.waiting:
            self._enter(Phase.STARTING)
            self._frames_streamed = 0
        elif self.phase in (Phase.AT_GOAL, Phase.FLYING):
            self._enter(Phase.FLYING)
            self.log.started_time_s = self.ekf.time_s
        return True

    def start_blocked(self, mission: Mission) -> str | None:
        """Why ``mission`` cannot start now, or None if it can."""
        if self.phase == Phase.HOLDING:
            return "the camera-loss failsafe is flying: it starts when the camera is back, or after landing"
        if not self.phase.waiting or mission.take_over_airborne:
            return None
        take_over = " (or upload it with take_over_airborne)"
        if self.status is not None and self.status.armed:
            return f"the vehicle is armed: it starts once the vehicle is disarmed on the floor{take_over}"
        return self._floor_problem(take_over)

    def _floor_problem(self, take_over: str) -> str | None:
        """Why the vehicle is not known to be on the floor, or None if it is (:meth:`Landed.problem`)."""
        return self._landed().problem(self.config.on_autopilot, take_over)

    def _landed(self) -> Landed:
        """The one "landed" fact: the autopilot's land detector and the settled estimate
        (:mod:`companion.flight.floor`)."""
        return Landed.of(self.landed_state, self.failsafe_config, self.ekf.x, self.ekf.P)

    def _waiting_at_rest(self) -> bool:
        """A mission waits while the vehicle sits disarmed (its estimate settling, or not yet on the
        floor): the frames must keep coming (a lock-step vehicle steps when a setpoint answers), so
        the core answers them at rest (a disarmed vehicle flies no setpoint)."""
        return self._queue.waiting and self.status is not None and not self.status.armed

    def _drop_reason(self, mission: Mission) -> str | None:
        """Why a queued ``mission`` is dropped now, or None."""
        return self._queue.drop_reason(mission, self.ekf.time_s)

    def _wait(self, mission: Mission, reason: str) -> None:
        if self.log.queued_time_s is None:
            self.log.queued_time_s = self.ekf.time_s
        queued = self._queue.queue(mission, reason, self.ekf.time_s)
        if queued is not None:
            self._actions.append(queued)

    # ----- the phases -----------------------------------------------------------------------------
    def _enter(self, phase: Phase) -> None:
        if phase not in TRANSITIONS[self.phase]:
            raise IllegalTransition(f"{self.phase.value} -> {phase.value}")
        self.phase = phase

    def _frame_arrived(self, frame: Frame) -> None:
        self.last_frame_ms, self.last_camera_s = frame.time_boot_ms, frame.time_s
        if self.phase == Phase.HOLDING:
            self._enter(Phase.FLYING)
            self._failsafe = None
            self._event("camera_restored", mission_id=self.log.mission_id, vehicle_time_s=frame.time_s)
        elif self.phase == Phase.LANDED:
            self._refine_touchdown()

    def _camera_gap(self) -> None:
        """Answering an IMU sample, the camera late: HOLDING once it has been gone for
        ``camera_timeout_s`` (the EKF coasts meanwhile, its P grows, and so does the LQG-Obstacle)."""
        gap_s = self.ekf.time_s - self.last_camera_s
        if self.phase in (Phase.HOLDING, Phase.LANDED) or gap_s <= self.config.camera_timeout_s:
            return  # holding already, or landed by it: answered at rest
        self._enter(Phase.HOLDING)
        self._failsafe = CameraLossFailsafe(self.controller, self.failsafe_config, self.columns)
        self.log.failsafes += 1
        self._event(
            "failsafe",
            reason=f"{self.config.estimate} lost",
            after_s=round(gap_s, 3),
            action="hold, then descend",
            position_m=self.ekf.x[quad.P],
        )

    def _guarded_input(self, controller: LqgObstacleController) -> Array | None:
        """This cycle's input. If computing it raises, the mission controller's hold (its last good
        model) is flown instead, idle before take-off; if even the hold raises, None."""
        try:
            return self._phase_input(controller)
        except Exception as exc:  # any failure of a cycle ends in a hold, never in the loop's end
            return self._hold_input(controller, describe_fault(exc))

    def _phase_input(self, controller: LqgObstacleController) -> Array:
        if self.phase == Phase.STARTING:
            return self._start_sequence()
        if self.phase == Phase.HOLDING:
            self.last_step = None
            return self._failsafe_input(self._failsafe)
        return self._mission_input(controller)

    def _settling_input(self) -> Array | None:
        """No mission flying: nothing, except at rest with the vehicle disarmed while a mission
        waits or after the camera-loss failsafe landed it (the frames are answered at rest, so that
        a lock-step vehicle's clock runs: the camera, back, then places it). Never after a
        take-over: the vehicle is someone else's."""
        return self._resting_input() if self._answers_at_rest() else None

    def _answers_at_rest(self) -> bool:
        """Disarmed, and a mission waits or the camera-loss failsafe landed the vehicle."""
        landed_here = self.phase == Phase.LANDED and self.status is not None and not self.status.armed
        return landed_here or self._waiting_at_rest()

    def _resting_input(self) -> Array:
        """Before the mission flies: motors idle on the floor (and disarmed), level at hover thrust
        in the air (:meth:`Landed.airborne`)."""
        armed = self.status is None or self.status.armed
        airborne = self._landed().airborne(self.status is not None and self.status.armed)
        return quad.hover_input(self.params) if airborne and armed else np.zeros(quad.N_INPUT)

    def _start_sequence(self) -> Array:
        """Stream setpoints, then ask for OFFBOARD, then arm (the vehicle needs a live stream
        first): each command is sent without waiting, its result handled by ``_on_command_result``
        cycles later. The setpoints hold the vehicle where it is: idle on the floor, level at hover
        thrust in the air (a ``take_over_airborne`` mission); never zero thrust in the air."""
        idle = self._resting_input()
        self._frames_streamed += self.last_frame_ms > self.answered_ms  # count frames, not repeats
        streamed = self._frames_streamed >= self.config.start_frames
        if streamed and self.command is None and self._autopilot_ready():
            self._send_command(self.dialect.rate_mode, self.dialect.rate_mode_command)
        return idle

    def _autopilot_ready(self) -> bool:
        """The autopilot may be asked for its rate mode: it has finished booting (HEARTBEAT's
        system_status past BOOT and CALIBRATING: ArduCopter acknowledges a mode set before it is
        ready, then resets it to STABILIZE), and a refusal's RETRY_AFTER_S has passed (ArduCopter
        refuses to arm for about 26 s after boot, saying why in its PreArm STATUSTEXTs)."""
        booting = self.status is not None and self.status.system_status in BOOTING
        return not booting and self.ekf.time_s >= self._retry_at_s

    def _mission_input(self, controller: LqgObstacleController) -> Array:
        """The mission controller's input; AT_GOAL (and its event) once the goal is reached."""
        ekf = self.ekf
        self._touchdown = None  # flying the mission (again): no longer where a failsafe landed it
        neighbours = self.neighbours.snapshot(ekf.time_s)
        step = self.last_step = controller.step(ekf.x, ekf.P, ekf.time_s, neighbours)
        self._share(step.target, step.waiting)  # before the setpoint: the others plan the next frame with it
        log = self.log
        watched = (self._watch.contact(controller, ekf, log), self._watch.model(ekf, log.mission_id))
        self._actions += [event for event in watched if event is not None]
        if step.fault is not None:
            self._fault("controller", step.fault, "hold")
            return step.u
        if self.phase == Phase.FLYING and controller.at_goal(ekf.x, ekf.P):
            self._enter(Phase.AT_GOAL)
            self.log.goal_time_s = ekf.time_s
            self._event(
                "goal_reached",
                mission_id=self.log.mission_id,
                vehicle_time_s=ekf.time_s,
                time_to_goal_s=self.time_to_goal_s(),
                position_m=ekf.x[quad.P],
            )
        return step.u

    def _hold_input(self, controller: LqgObstacleController, reason: str) -> Array | None:
        if self.phase == Phase.STARTING:
            self._fault("cycle", reason, "idle")
            return self._resting_input()
        try:
            step = controller.hold(self.ekf.x, self.ekf.time_s, reason)
        except Exception as exc:  # a bug in the hold itself: send nothing rather than a guess
            self._fault("cycle", f"{reason}; then the hold: {describe_fault(exc)}", "nothing sent")
            return None
        self.last_step = step
        self._fault("cycle", reason, "hold")
        return step.u

    def _failsafe_input(self, failsafe: CameraLossFailsafe) -> Array:
        """The camera-loss failsafe's input; its descent announced, its prediction shared, a disarm
        asked for when it asks."""
        ekf = self.ekf
        step = failsafe.step(ekf.x, ekf.P, ekf.time_s)
        if step.on_floor and self._touchdown is None:
            self._touchdown = position_estimate(ekf)
        self._share(step.target)  # None on the floor: where it touched down
        if step.fault is not None:
            self._fault("failsafe", step.fault, "hold")
        if step.descent_from_m is not None:
            self._event(
                "failsafe",
                reason=f"{self.config.estimate} lost",
                action="descend",
                position_m=ekf.x[quad.P],
                from_m=step.descent_from_m,
            )
        if step.disarm and self.command is None:  # asked again every disarm_retry_s until accepted
            self._send_command("disarm", DISARM_COMMAND)
        return step.u

    # ----- what the vehicle says ------------------------------------------------------------------
    def _send_command(self, name: str, command: tuple[float, ...]) -> None:
        self.command = name
        self._actions.append(Command(name, command))

    def _on_command_result(self, result: CommandResult) -> None:
        """The outcome of the command under way: OFFBOARD -> arm -> FLYING; disarm -> LANDED.
        A refusal or no answer is an event; the command is asked again when its phase next asks."""
        name, self.command = self.command, None
        if name is None:
            return  # not ours any more (the phase it was sent for has passed)
        if not result.accepted:
            fields = {"reason": result.describe()} if result.result is None else {"result": result.result}
            self._event("command_failed", command=name, **fields)
            if name != "disarm" and result.result is not None:
                self._frames_streamed = 0  # refused: stream again before asking again, and not at once
                self._retry_at_s = self.ekf.time_s + RETRY_AFTER_S
            return
        if name == self.dialect.rate_mode and self.phase == Phase.STARTING:
            self._send_command("arm", ARM_COMMAND)
        elif name == "arm" and self.phase == Phase.STARTING:
            self._armed()
        elif name == "disarm" and self.phase == Phase.HOLDING:
            self._landed_and_disarmed()

    def _armed(self) -> None:
        self._enter(Phase.FLYING)
        self.frame_owed = True
        if self.status is not None:  # both ACKs accepted: known before the next 1 Hz HEARTBEAT says so
            self.status = replace(self.status, armed=True, mode=self.status.dialect.rate_mode)
        self.log.started_time_s = self.ekf.time_s
        self._event("armed", mission_id=self.log.mission_id)

    def _landed_and_disarmed(self) -> None:
        self._enter(Phase.LANDED)
        self._failsafe = None
        if self.status is not None:  # accepted: known before the next 1 Hz HEARTBEAT says so
            self.status = replace(self.status, armed=False)
        self._event(
            "failsafe",
            reason=f"{self.config.estimate} lost",
            action="landed and disarmed",
            mission_id=self.log.mission_id,
        )

    def _on_status(self, status: VehicleStatus) -> None:
        was = self.status
        self.status = status
        self._queue.on_status(was, status)
        if status.armed and was is not None and was.armed and self.phase.waiting:
            # armed out of the companion's hands (two HEARTBEATs in a row: one sent before the
            # disarm may come after its ACK): it may be flown off
            self._touchdown = None
        out_of_offboard = not status.armed or status.mode != status.dialect.rate_mode
        # HEARTBEATs carry no time: one sent before OFFBOARD + arm may arrive after them (a
        # reordering link), so the vehicle leaving OFFBOARD counts once two in a row say so.
        suspect, self._status_suspect = self._status_suspect, self.phase.airborne and out_of_offboard
        if self.phase.airborne and out_of_offboard and suspect:
            self._enter(Phase.TAKEN_OVER)
            self._failsafe = None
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

    def _on_vehicle_clock_restart(self, reboot: VehicleReboot) -> None:
        """The vehicle's clock went back (a reboot) or jumped for good (the link restarted its
        stamps): the EKF restarts on the new time, the frame bookkeeping starts over, and an event
        says so. A rebooted autopilot is out of OFFBOARD; its HEARTBEATs end the flight."""
        time_s = reboot.time_usec * 1e-6
        self.ekf.restart_clock(time_s, f"vehicle clock {reboot.cause}")
        self.last_frame_ms = self.last_imu_ms = None
        self.answered_ms, self.last_camera_s = -1, time_s
        self._event(
            "vehicle_reboot", cause=reboot.cause, vehicle_time_s=round(time_s, 3), phase=self.phase.value
        )

    # ----- the estimate ---------------------------------------------------------------------------
    def _estimate(self, item: ImuMeasurement | CameraMeasurement | OdometryEstimate) -> None:
        """Feed a measurement to the EKF (:mod:`companion.flight.estimate`)."""
        feed(self.ekf, item, self.u, self._observation, self._odometry_reset)

    def _observation(self, item: ImuMeasurement | CameraMeasurement) -> Observation:
        return observation(item, self.altimeter_offset_m, self.config.on_autopilot)

    def _odometry_reset(self, estimate: OdometryEstimate) -> None:
        """The autopilot's estimator reset (its ``reset_counter`` moved): the estimate may jump. The
        filter takes the new estimate as it is (adopt), the controller forgets the targets it picked
        in the old one, and an ``estimate_reset`` event says so."""
        last, self._reset_counter = self._reset_counter, estimate.reset_counter
        if last is None or last == estimate.reset_counter:
            return
        if self.controller is not None:
            self.controller.estimate_jumped()
        self._event(
            "estimate_reset",
            level=logging.WARNING,
            source="odometry",
            reset_counter=estimate.reset_counter,
            vehicle_time_s=round(estimate.time_s, 3),
        )

    def _refine_touchdown(self) -> None:
        if self._touchdown is not None:
            self._touchdown = refined_touchdown(self._touchdown, self.ekf)

    # ----- sharing and reporting ------------------------------------------------------------------
    def _share(self, target: Array | None, waiting: bool = False) -> None:
        """This cycle's prediction for the other vehicles, before its setpoint
        (:func:`companion.flight.sharing.prediction_to_share`)."""
        ekf, vehicle_id = self.ekf, self.config.vehicle_id
        try:
            shared = prediction_to_share(self.controller, vehicle_id, ekf, target, waiting, self._touchdown)
        except Exception as exc:
            self._event(
                "share_failed",
                line=f"companion: could not share the prediction: {describe_fault(exc)}",
                level=logging.WARNING,
                reason=describe_fault(exc),
            )
            return
        if shared is not None:
            self._actions.append(Share(shared))

    def _event(self, name: str, /, line: str | None = None, level: int = logging.INFO, **fields: Any) -> None:
        self._actions.append(Event(name, fields, line, level))

    def _fault(self, stage: str, reason: str, action: str) -> None:
        """Count a failed cycle; report it (``controller_fault``) when due (FaultLog)."""
        event = self._reports.fault(stage, reason, action, self.ekf.time_s, self.log.mission_id)
        if event is not None:
            self._actions.append(event)

    def _recovered(self) -> None:
        """A cycle succeeded: end a fault episode, if one was under way (``controller_recovered``)."""
        event = self._reports.recovered(self.ekf.time_s, self.log.mission_id)
        if event is not None:
            self._actions.append(event)

    def time_to_goal_s(self) -> float | None:
        log = self.log
        if log.goal_time_s is None or log.started_time_s is None:
            return None
        return round(log.goal_time_s - log.started_time_s, 3)
