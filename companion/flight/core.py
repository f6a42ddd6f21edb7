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
import math
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion.control.controller import (
    ControlStep,
    LqgObstacleController,
    describe_fault,
)
from companion.control.failsafe import CameraLossFailsafe
from companion.control.neighbours import NeighbourTable, SharedPrediction
from companion.estimation.ekf import EKF, EkfConfig, EkfReset, noise_scale_for
from companion.estimation.mismatch import MismatchMonitor
from companion.flight.actions import Action, Command, Event, Share
from companion.flight.altimeter import altimeter_offset_m
from companion.flight.config import (
    BOOTING,
    CAMERA_PERIOD_S,
    CONTACT_CHECK_S,
    INERTIAL_COMPONENTS,
    MAX_PREDICTION_GAP_S,
    QUEUE_EXPIRY_S,
    RETRY_AFTER_S,
    FlightConfig,
)
from companion.flight.phases import TRANSITIONS, IllegalTransition, Phase
from companion.flight.records import AcceptedMission, FaultLog, FlightLog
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
from companion.models import quadrotor as quad
from mission.schema import Mission

Array = NDArray[np.float64]
Frame = CameraMeasurement | OdometryEstimate
# The model's earth field stands unless the first fix measures one further from it than this many
# of the magnetometer's sigmas, and than this fraction of the field (FlightCore._field_at_start)
FIELD_TOLERANCE_SIGMA = 4.0
# at least this fraction of the model's field: a single sample at the missions' highest noise (10x: a
# sigma near 10 % of the field per axis) never comes near it, a field of another place or in other
# units does
FIELD_TOLERANCE = 0.35


def _kind_of(reason: str) -> str:
    """The exception type a ``describe_fault`` reason starts with."""
    return reason.split(":", 1)[0]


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
        self.faults = FaultLog(config.fault_report_s)  # cycles flown as a hold because they failed
        self._ekf_resets = FaultLog(config.fault_report_s)  # for rate-limiting their reports
        self.ekf: EKF | None = None
        self.status: VehicleStatus | None = None
        self.landed_state: int | None = None  # EXTENDED_SYS_STATE's, where the autopilot sends it
        self.controller: LqgObstacleController | None = None
        self.columns: Array | None = None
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
        self._touchdown: tuple[Array, Array] | None = None
        self._status_suspect = False  # the last HEARTBEAT said not OFFBOARD/armed while flying
        self._queued: tuple[str, str] | None = None  # (mission id, reason) a mission_queued announced
        self._actions: list[Action] = []
        self._contact_checked_s = -float("inf")
        self._retry_at_s = -float("inf")  # a refused start command is asked again from this vehicle time
        self._reset_counter: int | None = None  # the autopilot's estimator resets (ODOMETRY)
        self._queued_since_s: float | None = None  # vehicle time the waiting mission was first queued
        self._armed_by_others = False  # the vehicle was armed (not by the companion) while it waited
        self._in_contact = False
        self.altimeter_offset_m = 0.0  # what the altimeter reads on the floor (start; altimeter.py)
        self.mismatch = MismatchMonitor()  # the file against the disturbance estimate (model_mismatch)

    # ----- the runner's side ------------------------------------------------------------------
    def take_actions(self) -> list[Action]:
        """The commands, events and predictions since the last call, in the order they arose."""
        actions, self._actions = self._actions, []
        return actions

    def start(self, streams: Streams) -> None:
        """The filter at the first frame: at the camera's fix, or the autopilot's estimate."""
        self.status, self.dialect = streams.status, streams.status.dialect
        noise_scale = noise_scale_for(self.config.ekf_noise_scale)
        lqg = self.config.controller.lqg
        config = EkfConfig(wind=lqg.wind, disturbance=lqg.states.disturbance)  # the controller model's
        if streams.odometry is not None:
            self.ekf = EKF.from_odometry(streams.odometry, self.params, noise_scale, config=config)
        else:
            self.params = self._field_at_start(streams)
            self.altimeter_offset_m = self._altimeter_at_start(streams)
            cam, altitude_m = streams.camera, streams.imu.altitude_m
            self.ekf = EKF.from_camera(
                cam.b,
                cam.rho_rad,
                streams.attitude.yaw_rad,
                self.params,
                noise_scale,
                time_s=cam.time_s,
                altitude_m=None if altitude_m is None else altitude_m - self.altimeter_offset_m,
                config=config,
            )
        frame = streams.odometry or streams.camera
        self.last_frame_ms, self.last_camera_s = frame.time_boot_ms, frame.time_s

    def _altimeter_at_start(self, streams: Streams) -> float:
        """The altimeter's offset for the flight (:mod:`companion.flight.altimeter`), with an
        ``altimeter_zeroed`` event when it reads from another zero than the floor."""
        offset = altimeter_offset_m(streams, self.params)
        if offset:
            altitude_m = round(streams.imu.altitude_m, 3)
            self._event("altimeter_zeroed", offset_m=round(offset, 3), altitude_m=altitude_m)
        return offset

    def _field_at_start(self, streams: Streams) -> quad.QuadrotorParams:
        """The params the camera EKF flies with: the model's, or with the earth's field calibrated
        at the first fix when the magnetometer measures one the model's cannot explain.

        The first fix's field (body), turned into the world by the autopilot's attitude
        (ATTITUDE), is the field the vehicle sits in. If it is further from the model's
        (``k_d_gauss``) than the magnetometer's noise explains (``FIELD_TOLERANCE_SIGMA`` of its
        sigma at the planned noise, at least ``FIELD_TOLERANCE`` of the model's field), it becomes
        the world's field, and the magnetometer's sigma scales with its magnitude (the model's
        relative noise, so also a field in other units: ArduPilot's HIGHRES_IMU sends micro-gauss).
        A ``field_calibrated`` event says so. The heading is then the autopilot's, as the EKF's
        start heading is (the overhead camera sees no heading)."""
        params = self.params
        model = params.k_d
        measured = streams.attitude.R_enu_flu @ np.asarray(streams.imu.mag_flu_gauss, dtype=float)
        noise = max(self.config.ekf_noise_scale, 1.0)
        sigma_norm = float(np.linalg.norm(params.sensor_std[quad.Z_D])) * noise
        model_norm = float(np.linalg.norm(model))
        tolerance = max(FIELD_TOLERANCE_SIGMA * sigma_norm, FIELD_TOLERANCE * model_norm)
        off = float(np.linalg.norm(measured - model))
        scale = float(np.linalg.norm(measured)) / model_norm
        if not (np.all(np.isfinite(measured)) and scale > 0.0) or off <= tolerance:
            return params
        sensor_std = params.sensor_std.copy()
        sensor_std[quad.Z_D] *= scale
        east, north, up = measured / np.linalg.norm(measured)
        self._event(
            "field_calibrated",
            field_enu=np.round(measured, 6),
            model_field_enu=model,
            magnitude_vs_model=round(scale, 6),
            declination_deg=round(math.degrees(math.atan2(east, north)), 2),
            inclination_deg=round(math.degrees(math.atan2(-up, math.hypot(east, north))), 2),
            attitude_yaw_deg=round(math.degrees(streams.attitude.yaw_rad), 2),
            vehicle_time_s=round(streams.imu.time_s, 3),
        )
        return replace(params, k_d_gauss=tuple(float(c) for c in measured), sensor_std=sensor_std)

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
                stamp_ms = -(-item.time_usec // 1000)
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
        self._report_ekf_resets()
        if newest is not None:
            self._frame_arrived(newest)
        return newest, skipped

    def owes_answer(self) -> bool:
        """A lock-step vehicle holds its time until a setpoint answers its current frame: while
        starting (a mission waits or its commands are under way), and the frame the arming ACK
        came in, once FLYING."""
        waiting = self.phase == Phase.STARTING or self.frame_owed or self._waiting_at_rest()
        return waiting and self.last_frame_ms is not None and self.answered_ms < self.last_frame_ms

    def camera_less_frame(self) -> bool:
        """Flying, and an unanswered IMU sample a whole frame newer than the last camera frame."""
        imu_ms, frame_ms = self.last_imu_ms, self.last_frame_ms
        return (
            self.phase.airborne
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
            self._queued = self._queued_since_s = None
            return True
        if self.phase == Phase.AT_GOAL and not pending.warm(now_s, self.config.warm_wait_s):
            return False  # hovering: the next mission starts once its first models are built, not before
        wait = self.start_blocked(controller.mission)
        if wait is not None:
            self._queue(controller.mission, wait)
            return False
        ekf, noise_scale = self.ekf, noise_scale_for(controller.mission.noise_scale)
        if ekf.noise_scale != noise_scale:
            # retuned to the mission's noise, built before anything is committed: a failure leaves
            # the mission pending
            ekf = EKF(ekf.x, ekf.P, ekf.time_s, self.params, noise_scale, ekf.config)
        self.controller, self.columns, self.ekf, self._queued = controller, columns, ekf, None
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
        """Why the vehicle is not known to be on the floor, or None if it is: the autopilot's land
        detector, where it sends one, must not say otherwise, and the estimate must have settled
        (never one early estimate: right after the first fix it is as uncertain as the filter's
        prior) on the floor. Flying on the camera, the companion's own estimate decides (so a
        flight is the same whenever the autopilot's once-a-second landed state arrives); flying
        on the autopilot's estimate, whose floor is the autopilot's, its land detector does."""
        landed = self.landed_state
        if landed not in (None, mavlink2.MAV_LANDED_STATE_UNDEFINED, mavlink2.MAV_LANDED_STATE_ON_GROUND):
            return f"the autopilot says the vehicle is not on the ground{take_over}"
        if self.config.on_autopilot and landed == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            return None  # flying on the autopilot's estimate: its land detector is the authority
        if not self.failsafe_config.settled(self.ekf.P):
            return "the estimate is settling after its first fix: it starts once its altitude is known"
        if not self.failsafe_config.on_floor(self.ekf.x):
            return f"the vehicle is off the floor: it starts once it has landed and disarmed{take_over}"
        return None

    def _waiting_at_rest(self) -> bool:
        """A mission waits while the vehicle sits disarmed (its estimate settling, or not yet on the
        floor): the frames must keep coming (a lock-step vehicle steps when a setpoint answers), so
        the core answers them at rest (a disarmed vehicle flies no setpoint)."""
        return self._queued is not None and self.status is not None and not self.status.armed

    def _drop_reason(self, mission: Mission) -> str | None:
        """Why a queued ``mission`` is dropped now, or None."""
        if self._queued is None or self._queued[0] != mission.mission_id:
            return None
        if self._armed_by_others:
            return "someone else armed the vehicle while the mission waited: upload it again"
        if self.ekf.time_s - self._queued_since_s > QUEUE_EXPIRY_S:
            return f"it waited over {QUEUE_EXPIRY_S:g} s to start: upload it again"
        return None

    def _queue(self, mission: Mission, reason: str) -> None:
        if self.log.queued_time_s is None:
            self.log.queued_time_s = self.ekf.time_s
        if self._queued is None or self._queued[0] != mission.mission_id:
            self._queued_since_s, self._armed_by_others = self.ekf.time_s, False
        if self._queued != (mission.mission_id, reason):
            self._queued = (mission.mission_id, reason)
            self._event("mission_queued", mission_id=mission.mission_id, reason=reason)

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
        if self.phase == Phase.HOLDING or gap_s <= self.config.camera_timeout_s:
            return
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
        """No mission flying: nothing, except while a mission waits with the vehicle disarmed (the
        frames are answered at rest, so that a lock-step vehicle's clock runs)."""
        return self._resting_input() if self._waiting_at_rest() else None

    def _resting_input(self) -> Array:
        """Before the mission flies: motors idle on the floor (and disarmed), level at hover thrust
        in the air: where the autopilot's land detector says, else the settled estimate, else (just
        started) wherever the vehicle is armed."""
        armed = self.status is None or self.status.armed
        if self.landed_state not in (None, mavlink2.MAV_LANDED_STATE_UNDEFINED):
            airborne = self.landed_state != mavlink2.MAV_LANDED_STATE_ON_GROUND
        elif self.failsafe_config.settled(self.ekf.P):
            airborne = not self.failsafe_config.on_floor(self.ekf.x)
        else:
            airborne = self.status is not None and self.status.armed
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
        self._watch_contact(controller)
        self._watch_model()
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
            self._touchdown = self._position_estimate()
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

    def _watch_contact(self, controller: LqgObstacleController) -> None:
        """Every CONTACT_CHECK_S: does the estimate say the vehicle is inside an obstacle grown by
        its radius (it touched what it could not see, or its model is wrong)? Each such episode is an
        ``estimate_contact`` event and counts in the summary (``estimate_contacts``)."""
        ekf = self.ekf
        if ekf.time_s - self._contact_checked_s < CONTACT_CHECK_S:
            return
        self._contact_checked_s = ekf.time_s
        clearance_m = controller.clearance_m(ekf.x[quad.P], ekf.time_s)
        log = self.log
        log.estimate_min_clearance_m = min(log.estimate_min_clearance_m, clearance_m)
        inside, was_inside = clearance_m < 0.0, self._in_contact
        self._in_contact = inside
        if inside and not was_inside:
            log.estimate_contacts += 1
            self._event(
                "estimate_contact",
                level=logging.WARNING,
                depth_m=round(-clearance_m, 3),
                position_m=ekf.x[quad.P],
                count=log.estimate_contacts,
                mission_id=log.mission_id,
                vehicle_time_s=round(ekf.time_s, 3),
            )

    def _watch_model(self) -> None:
        """The first time the disturbance estimate and the camera's innovations say the airframe file
        is wrong (companion.estimation.mismatch): a ``model_mismatch`` event with the estimated vehicle
        beside the file's."""
        reasons = self.mismatch.observe(self.ekf)
        if reasons:
            self._event(
                "model_mismatch",
                level=logging.WARNING,
                line=f"companion: the airframe file is off: {'; '.join(reasons)}",
                reasons=reasons,
                **self.mismatch.estimates(self.ekf),
                mission_id=self.log.mission_id,
                vehicle_time_s=round(self.ekf.time_s, 3),
            )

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
        if self._queued is not None and status.armed and was is not None and not was.armed:
            self._armed_by_others = True  # armed while a mission waited: not by the companion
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
        """Feed a measurement to the EKF (the autopilot's estimate is adopted); an exception in it
        resets the filter (it stays finite)."""
        gap_s = item.time_s - self.ekf.time_s
        if gap_s > MAX_PREDICTION_GAP_S:
            # a gap the IMU did not fill (a clock restart whose new time came later, a spoofed BOOT
            # HEARTBEAT, a link down): restart there rather than integrate it (at 600 s, 36,000 steps)
            self.ekf.restart_clock(item.time_s, f"a gap of {gap_s:.3g} s in the measurements")
        try:
            if isinstance(item, OdometryEstimate):
                self._odometry_reset(item)
                self.ekf.adopt(item, self.u)
            else:
                self.ekf.process(item.time_s, *self._observation(item), self.u)
        except Exception as exc:  # a bug in the filter must not cost the flight
            self.ekf.reset(f"exception in process: {describe_fault(exc)}")

    def _observation(self, item: ImuMeasurement | CameraMeasurement) -> tuple[Array, NDArray[np.int_]]:
        """z and its components; flying on the autopilot's estimate, the IMU's accelerometer and gyro
        only (INERTIAL_COMPONENTS)."""
        z, components = item.observation()
        if isinstance(item, ImuMeasurement) and self.altimeter_offset_m:
            z = np.where(components == quad.Z_ETA, z - self.altimeter_offset_m, z)
        if isinstance(item, ImuMeasurement) and self.config.on_autopilot:
            keep = np.isin(components, INERTIAL_COMPONENTS)
            return z[keep], components[keep]
        return z, components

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

    def _report_ekf_resets(self) -> None:
        """Report (``ekf_reset``) the EKF's resets since the last call, when due."""
        for reset in self.ekf.take_resets() if self.ekf is not None else ():
            if self._ekf_resets.fault(f"{reset.group} {reset.cause}", reset.time_s):
                self._report_ekf_reset(reset)

    def _report_ekf_reset(self, reset: EkfReset) -> None:
        self._event(
            "ekf_reset",
            line=f"companion: {reset.describe()} (reset {self.ekf.counters.resets})",
            level=logging.WARNING,
            group=reset.group,
            cause=reset.cause,
            gated_in_row=reset.gated_in_row,
            nis=round(reset.nis, 3),  # NaN (not computed) is published as null
            nis_mean=round(reset.nis_mean, 3),
            count=self.ekf.counters.resets,
            mission_id=self.log.mission_id,
            vehicle_time_s=round(reset.time_s, 3),
        )

    def _position_estimate(self) -> tuple[Array, Array]:
        """The estimate's position (m, world) and its covariance (m^2), copied."""
        return self.ekf.x[quad.P].copy(), self.ekf.P[quad.P, quad.P].copy()

    def _refine_touchdown(self) -> None:
        """Landed where the failsafe put it, the camera back: the touchdown shared becomes the
        estimate now whenever that is surer (a smaller trace of the position covariance) than the
        IMU-coasted one the vehicle touched down with. Disarmed on the floor, it has not moved."""
        if self._touchdown is None:
            return
        now = self._position_estimate()
        if np.trace(now[1]) < np.trace(self._touchdown[1]):
            self._touchdown = now

    # ----- sharing and reporting ------------------------------------------------------------------
    def _share(self, target: Array | None, waiting: bool = False) -> None:
        """This cycle's prediction for the other vehicles, before its setpoint (in lock-step the
        fleet's next frame comes as soon as every setpoint is in, and each vehicle must plan it
        with the others' predictions of this one).

        Toward ``target``: the one the mission's selection chose, or the camera failsafe's (its
        covariance grows as the EKF coasts). With none: on the floor after the failsafe landed it
        the vehicle stays where it touched down, so it shares that (its estimate and covariance
        then, held: a parked vehicle for the others to go by; refined with the camera back),
        stamped now; nothing once it has been armed out of the companion's hands, or if it left
        its failsafe before touching down (the others keep out of a growing sphere)."""
        ekf, vehicle_id, controller = self.ekf, self.config.vehicle_id, self.controller
        try:
            if target is not None:
                shared = controller.shared_prediction(vehicle_id, ekf.x, ekf.P, target, ekf.time_s, waiting)
            elif self._touchdown is not None:
                shared = SharedPrediction.parked(
                    vehicle_id, ekf.time_s, controller.robot_radius_m, *self._touchdown
                )
            else:
                return
        except Exception as exc:
            self._event(
                "share_failed",
                line=f"companion: could not share the prediction: {describe_fault(exc)}",
                level=logging.WARNING,
                reason=describe_fault(exc),
            )
            return
        self._actions.append(Share(shared))

    def _event(self, name: str, /, line: str | None = None, level: int = logging.INFO, **fields: Any) -> None:
        self._actions.append(Event(name, fields, line, level))

    def _fault(self, stage: str, reason: str, action: str) -> None:
        """Count a failed cycle; report it (``controller_fault``) when due (FaultLog)."""
        time_s, faults = self.ekf.time_s, self.faults
        if not faults.fault(f"{stage} {_kind_of(reason)}", time_s):
            return
        self._event(
            "controller_fault",
            line=f"companion: controller fault {faults.count} at t={time_s:.3f} s ({stage}): {reason}; "
            f"{action}",
            level=logging.WARNING,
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
        self._event(
            "controller_recovered",
            line=f"companion: controller recovered after {cycles} faulty cycles ({after_s:.3f} s)",
            level=logging.WARNING,
            faulty_cycles=cycles,
            after_s=round(after_s, 3),
            count=self.faults.count,
            mission_id=self.log.mission_id,
            vehicle_time_s=round(self.ekf.time_s, 3),
        )

    def time_to_goal_s(self) -> float | None:
        log = self.log
        if log.goal_time_s is None or log.started_time_s is None:
            return None
        return round(log.goal_time_s - log.started_time_s, 3)
