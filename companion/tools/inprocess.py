"""One in-process flight: the simulated vehicle and the daemon's flight core in lock-step, no sockets.

As rotorpy's ``simulate()``, :func:`fly_in_process` wires the same physics (a
:class:`sim_vehicle.physics.Physics` backend, behind the simulator's autopilot:
:class:`sim_vehicle.vehicle.SimulatedVehicle`) to the same companion code a vehicle flies: the
flight core (:class:`companion.flight.core.FlightCore`: the phases, the start sequence with its
OFFBOARD and arm commands, the EKF, the controller, the camera-loss failsafe and the fault
handling). Their messages go through :class:`Wire`: the simulator's and the companion's own
encoders and decoders, packed and parsed, so each side sees what the other would send it
(float32 fields); only the sockets and the wall clock are missing. One control cycle per camera
period (1/30 s):

1. the core turns the estimate (x_hat, P) into u = [w* (FLU, rad/s), phi* (N)]: relinearize
   about the nearest hover (Eq. 28-29), select the target outside the LQG-Obstacle along the
   guiding path (Section V-A, Eq. 25) and u = u_bar - L dx + E c (Eq. 19);
2. the vehicle's autopilot flies the setpoint through one camera period (``step_period``);
3. that period's IMU samples, then its camera sample, update the EKF with u held (Eq. 26-27), in
   the order the daemon processes them.

The companion side sees only the messages; the simulator's truth is read only to score the
flight and the estimator's honesty (its NEES, :func:`nees`, once per second of flight).
``lqgo batch`` flies it over many seeds; ``lqgo bench`` records its cycles through ``observer`` and
replays them timed.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, Iterator, NamedTuple

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion.control.controller import ControllerConfig, ControlStep, LqgObstacleController
from companion.control.failsafe import clear_columns
from companion.control.neighbours import SharedPrediction
from companion.estimation.ekf import EKF
from companion.flight.actions import Command, Event, Share
from companion.flight.config import FlightConfig
from companion.flight.core import FlightCore
from companion.flight.records import AcceptedMission
from companion.mavlink.ids import (
    AUTOPILOT_COMPONENT_ID,
    CAMERA_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    COMPANION_SYSTEM_ID,
)
from companion.mavlink.measurements import (
    CameraMeasurement,
    CommandResult,
    ImuMeasurement,
    Item,
    LandedState,
    StatusText,
    Streams,
    attitude_of,
    camera_of,
    imu_of,
    status_of,
)
from companion.mavlink.setpoint import set_attitude_target, wire_setpoint
from companion.models import quadrotor as quad
from companion.models.airframe import Airframe, load_airframe
from mission.schema import Mission
from sim_vehicle import telemetry
from sim_vehicle.physics import PeriodResult, Physics, PhysicsConfig, make_physics
from sim_vehicle.vehicle import SimulatedVehicle

Array = NDArray[np.float64]

NEES_PERIOD_S = 1.0  # flight time between two NEES samples: t = 1, 2, ... s after take-off
# Position and velocity (quad.P, quad.V): the covariance the LQG-Obstacle's chance constraint uses.
NEES_STATES = slice(quad.P.start, quad.V.stop)
NEES_DOF = NEES_STATES.stop - NEES_STATES.start
STATUS_PERIODS = 30  # camera periods between two HEARTBEATs (1 Hz)
MAX_START_S = 20.0  # vehicle time a flight may wait for its mission to start, beyond max_time_s


@dataclass(frozen=True)
class InProcessConfig:
    """How long an in-process flight lasts (simulated time throughout)."""

    max_time_s: float = 60.0  # from take-off; a flight still going then ends as it stands
    hover_after_goal_s: float = 1.0  # flying on after the controller declares the goal
    # from take-off: the camera's frames stop for good (the camera-loss failsafe's Monte-Carlo,
    # ``lqgo batch --camera-lost-after``); the flight ends when the failsafe has landed and disarmed
    camera_lost_after_s: float | None = None


class FlightStatus(enum.Enum):
    """How an in-process flight ended, judged from the simulator's truth: the first that applies."""

    COLLIDED = "collided"  # the vehicle touched an obstacle, whatever happened after
    GOAL_REACHED = "goal_reached"  # the controller declared the goal with the truth within its tolerance
    GOAL_MISSED = "goal_missed"  # the controller declared the goal; the truth was outside the tolerance
    LANDED = "landed"  # the camera-loss failsafe landed and disarmed the vehicle (camera_lost_after_s)
    TIMEOUT = "timeout"  # max_time_s passed without the controller declaring the goal (e.g. holding)


@dataclass(frozen=True)
class FlightResult:
    """The score of one in-process flight. ``goal_reached`` and ``collisions == 0`` together are
    ``status is FlightStatus.GOAL_REACHED``."""

    mission: str  # the mission's name
    noise_scale: float  # of the simulated noise (x the paper's)
    seed: int
    constraint: str
    goal_reached: bool  # the controller declared the goal and the truth was within tolerance then
    true_distance_at_goal_m: float | None  # when the controller declared the goal
    time_to_goal_s: float | None  # from take-off to the controller declaring the goal
    collisions: int
    min_clearance_m: float  # over the whole flight, from the robot's sphere to the nearest obstacle
    final_position_m: tuple[float, float, float]  # true, world ENU
    hold_cycles: int  # cycles with no safe target
    cycles: int  # control cycles flown (one per camera period, take-off to the end)
    saturated_cycles: int  # cycles whose u-bar - L dx + E c was outside the rate or thrust limits (clamped)
    cycle_ms_median: float  # controller step plus EKF update, wall clock
    cycle_ms_p99: float
    status: FlightStatus
    ekf_resets: int  # EKF resets over the whole flight, on the floor included (EkfCounters.resets)
    nees_samples: tuple[float, ...]  # position-velocity NEES (:func:`nees`) at t = 1, 2, ... s flown
    nees_mean: float | None  # their mean; None for a flight shorter than NEES_PERIOD_S
    failsafes: int = 0  # the companion's failsafe episodes (camera lost)
    # landed by the camera-loss failsafe (else None): the true touchdown's horizontal distance (m)
    # from where the failsafe held (its estimate then), and the estimate's horizontal error there
    landed_from_hold_m: float | None = None
    touchdown_error_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """As JSON: one key per field, ``status`` as its string value, tuples as lists."""
        body = {f.name: getattr(self, f.name) for f in fields(self)}
        return {
            **body,
            "final_position_m": list(self.final_position_m),
            "status": self.status.value,
            "nees_samples": list(self.nees_samples),
        }


class Measurement(NamedTuple):
    """One sensor sample as the EKF takes it: its vehicle time, z and the observation components."""

    time_s: float
    z: Array
    components: NDArray[np.int_]


@dataclass(frozen=True)
class CycleRecord:
    """One control cycle, as :func:`fly_in_process` hands it to its observer after the EKF update.

    ``step.u`` was in force through ``period``. ``x_before``, ``P_before`` (at ``time_before_s``)
    are the EKF before that period's ``measurements``; ``x_hat``, ``P`` (at ``time_s``) after them,
    the estimate the next cycle's controller sees. The arrays are copies the observer may keep.
    """

    index: int
    step: ControlStep
    period: PeriodResult
    x_before: Array
    P_before: Array
    time_before_s: float
    measurements: tuple[Measurement, ...]
    x_hat: Array
    P: Array
    time_s: float


def params_for(mission: Mission, airframe: Airframe | None = None) -> quad.QuadrotorParams:
    """The vehicle flying ``mission``: the airframe's model (default the paper's) with the robot
    radius planning and the collision truth use, the larger of the world's and the airframe's."""
    airframe = airframe or load_airframe()
    return replace(airframe.params, robot_radius_m=airframe.vehicle_radius_m(mission.world.robot_radius_m))


def mission_physics(mission: Mission, physics: PhysicsConfig = PhysicsConfig()) -> PhysicsConfig:
    """``physics`` (backend, airframe, wind, ...) starting at the mission's start, with its noise scale."""
    start = (float(mission.start[0]), float(mission.start[1]))
    return replace(physics, noise_scale=mission.noise_scale, start_enu_m=start)


def measurements(items: list) -> tuple[Measurement, ...]:
    """The measurements among ``items`` as the EKF takes them, in their order."""
    return tuple(
        Measurement(item.time_s, *item.observation())
        for item in items
        if isinstance(item, (ImuMeasurement, CameraMeasurement))
    )


def nees(x_hat: Array, P: Array, x_true: Array) -> float:
    """The normalized estimation error squared of position and velocity (Bar-Shalom, Li and
    Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, Sec. 5.4.2):
    eps = e^T P_pv^-1 e with e = x_hat[0:6] - x_true[0:6] and P_pv = P[0:6, 0:6]. For a consistent
    filter eps is chi-square with NEES_DOF = 6 degrees of freedom (mean 6). ``x_hat`` and ``P`` may
    carry the wind state after the paper's 13; ``x_true`` is the paper's 13-D state."""
    e = x_hat[NEES_STATES] - x_true[NEES_STATES]
    return float(e @ np.linalg.solve(P[NEES_STATES, NEES_STATES], e))


def flight_physics(
    mission: Mission, physics: PhysicsConfig | None, seed: int | None, noise_scale: float | None
) -> PhysicsConfig:
    """The simulator a flight of ``mission`` uses: ``physics`` (default: the mission's own), with
    ``seed`` and ``noise_scale`` replaced where given."""
    base = physics or mission_physics(mission)
    given = {"seed": seed, "noise_scale": noise_scale}
    return replace(base, **{name: value for name, value in given.items() if value is not None})


class Wire:
    """The messages between the companion and the simulated vehicle as each side receives them:
    encoded by the simulator's and the companion's own encoders, packed and parsed (float32 fields,
    whole microseconds), decoded by the link's decoders; no sockets."""

    def __init__(self, system_id: int) -> None:
        self.vehicle = mavlink2.MAVLink(None, system_id, AUTOPILOT_COMPONENT_ID)
        self.camera = mavlink2.MAVLink(None, system_id, CAMERA_COMPONENT_ID)
        self.companion = mavlink2.MAVLink(None, COMPANION_SYSTEM_ID, COMPANION_COMPONENT_ID)
        self.system_id = system_id

    @staticmethod
    def _through(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
        return mav.decode(bytearray(msg.pack(mav)))

    def frame(self, period: PeriodResult) -> list[Item]:
        """A camera period's messages in the simulator's order: HIGHRES_IMU per sample, then the
        camera's LANDING_TARGET, which closes the frame."""
        imu = [
            imu_of(self._through(self.vehicle, telemetry.highres_imu(self.vehicle, s))) for s in period.imu
        ]
        camera = self._through(self.camera, telemetry.landing_target(self.camera, period.camera))
        return [*imu, camera_of(camera)]

    def status(self, vehicle: SimulatedVehicle) -> list[Item]:
        """HEARTBEAT and EXTENDED_SYS_STATE, as the vehicle sends them once a second."""
        heartbeat = telemetry.heartbeat(self.vehicle, vehicle.personality, vehicle.autopilot)
        sys_state = self.vehicle.extended_sys_state_encode(
            mavlink2.MAV_VTOL_STATE_UNDEFINED, vehicle.landed_state()
        )
        return [status_of(self._through(self.vehicle, heartbeat), 0.0), LandedState(sys_state.landed_state)]

    def streams(self, period: PeriodResult, vehicle: SimulatedVehicle) -> Streams:
        """What ``VehicleLink.connect`` returns after the vehicle's first frame."""
        *imu, camera = self.frame(period)
        attitude = attitude_of(
            self._through(self.vehicle, telemetry.attitude(self.vehicle, period.truth[-1]))
        )
        return Streams(self.status(vehicle)[0], attitude, imu[-1], camera)

    def setpoint(self, vehicle: SimulatedVehicle, u: Array, time_boot_ms: int) -> None:
        """SET_ATTITUDE_TARGET answering the frame at ``time_boot_ms``, as the vehicle decodes it."""
        rates_frd, thrust = wire_setpoint(u, vehicle.sim.params.max_thrust_n)
        msg = self._through(
            self.companion,
            set_attitude_target(self.companion, rates_frd, thrust, time_boot_ms, self.system_id),
        )
        vehicle.setpoint(np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]), msg.thrust)

    @staticmethod
    def command(vehicle: SimulatedVehicle, command: Command) -> CommandResult:
        """A start or landing command carried out by the vehicle, and its result."""
        number, *params = (*command.command, 0.0, 0.0, 0.0)
        number = int(number)
        if number == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            outcome = vehicle.arm_disarm(params[0], params[1])
        elif number == mavlink2.MAV_CMD_DO_SET_MODE:
            outcome = vehicle.do_set_mode(params[0], params[1], params[2])
        else:
            return CommandResult(number, mavlink2.MAV_RESULT_UNSUPPORTED)
        accepted = outcome is not None and outcome.accepted
        return CommandResult(number, mavlink2.MAV_RESULT_ACCEPTED if accepted else mavlink2.MAV_RESULT_DENIED)


class InProcessVehicle:
    """One vehicle flown in process: the simulated vehicle (physics, its autopilot) and the flight
    core (the daemon's), in lock-step over :class:`Wire`. ``cycle`` answers the current frame and
    steps one camera period; ``shares`` collects the predictions the core shared."""

    def __init__(
        self,
        mission: Mission,
        physics: PhysicsConfig,
        controller_config: ControllerConfig | None = None,
        *,
        vehicle_id: int = 1,
        flight: FlightConfig = FlightConfig(),
        camera_lost_after_s: float | None = None,
    ) -> None:
        params = params_for(mission, load_airframe(physics.airframe))
        world = replace(mission.world, robot_radius_m=params.robot_radius_m)
        self.mission = replace(mission, world=world, noise_scale=physics.noise_scale)
        self.sim = make_physics(params, self.mission.world, physics)
        self.vehicle = SimulatedVehicle(self.sim)
        self.wire = Wire(vehicle_id)
        config = replace(flight, vehicle_id=vehicle_id, controller=controller_config or ControllerConfig())
        self.core = FlightCore(config, params)  # the file's vehicle, whatever the simulated one is
        first, _ = self.vehicle.step_period()
        self.core.start(self.wire.streams(first, self.vehicle))
        yaw_rad = quad.yaw_of(self.core.ekf.x[quad.R])
        controller = LqgObstacleController(self.mission, params, config.controller, yaw_rad)
        self.pending: AcceptedMission | None = AcceptedMission(
            controller, clear_columns(controller, self.core.failsafe_config)
        )
        self.periods = 1
        self.shares: list[SharedPrediction] = []
        self.cycle_ms: list[float] = []  # the companion's work per mission cycle (wall clock)
        self.holds = self.saturated = 0
        self.goal: tuple[float, float] | None = None  # (time to goal, true distance to it) when declared
        self.events: list[Event] = []
        self.unanswered = 0  # frames left unanswered while a mission waited to start
        self.camera_lost_after_s = camera_lost_after_s  # from take-off, the camera's frames stop
        self.hold_m: Array | None = None  # where the camera-loss failsafe held (its estimate then)
        self.touchdown: tuple[Array, Array] | None = None  # (truth, estimate) once landed and disarmed

    @property
    def flying_s(self) -> float:
        """Vehicle time since the mission started (0 before)."""
        started = self.core.log.started_time_s
        return 0.0 if started is None else self.core.ekf.time_s - started

    def cycle(self) -> tuple[PeriodResult, ControlStep | None, tuple[Array, Array, float], list[Item]]:
        """Answer the current frame (the daemon's cycle), step one camera period, take its messages:
        the period, the mission step flown through it (None: not the mission's), the estimate before
        the period's messages and the messages."""
        t0 = time.perf_counter()
        dead_reckoning = self.core.camera_less_frame()  # the frame came without its camera message
        u, step = self._answer(dead_reckoning)
        work_s = time.perf_counter() - t0
        if u is not None:
            time_boot_ms = self.core.frame_ms(dead_reckoning)
            self.wire.setpoint(self.vehicle, u, time_boot_ms)
            self.core.answered(u, time_boot_ms)
        elif self.pending is not None:
            self.unanswered += 1  # a lock-step vehicle would wait here for ever: a deadlock
        period, notices = self.vehicle.step_period()
        self.periods += 1
        items: list[Item] = self.wire.frame(period)
        if self._camera_lost():
            items = [item for item in items if not isinstance(item, CameraMeasurement)]
        if self.periods % STATUS_PERIODS == 0:
            items = self.wire.status(self.vehicle) + items
        items += [StatusText(int(n.severity), n.text) for n in notices]
        ekf = self.core.ekf
        before = (ekf.x.copy(), ekf.P.copy(), ekf.time_s)
        t1 = time.perf_counter()
        self.core.receive(items)
        work_s += time.perf_counter() - t1
        for _ in self._handing_back():
            pass
        if step is not None:
            self.cycle_ms.append(1e3 * work_s)
            self.holds += step.holding
            self.saturated += step.saturated
        if self.goal is None and self.core.log.goal_time_s is not None:
            truth_m = float(np.linalg.norm(self.sim.state[quad.P] - self.mission.goal))
            self.goal = (self.core.time_to_goal_s(), truth_m)
        return period, step, before, items

    def _camera_lost(self) -> bool:
        lost_after_s = self.camera_lost_after_s
        return (
            lost_after_s is not None
            and self.core.log.started_time_s is not None
            and (self.flying_s >= lost_after_s)
        )

    def _answer(self, dead_reckoning: bool) -> tuple[Array | None, ControlStep | None]:
        """The input answering the current frame, as the daemon's loop gets it: the mission taken
        when it may start, then the core's input (dead reckoning: a frame without its camera
        message, answered at its newest IMU sample); a command's result comes back before the frame
        is answered (a lock-step vehicle holds its time for it)."""
        core = self.core
        if core.take_pending(self.pending, 0.0):
            self.pending = None
        self._carry_out()
        steps_before = core.last_step
        u = core.input(dead_reckoning)
        for _ in self._handing_back():
            if u is None and core.owes_answer():
                u = core.input(dead_reckoning)
        step = core.last_step if core.phase.airborne and core.last_step is not steps_before else None
        return u, step

    def _handing_back(self) -> Iterator[None]:
        """Every command's result back to the core, as the link's ACKs come, round by round (after
        each the caller may act) until the core's actions return none."""
        results = self._carry_out()
        while results:
            self.core.receive(results)
            yield
            results = self._carry_out()

    def _carry_out(self) -> list[CommandResult]:
        """The core's actions: commands carried out by the vehicle (their results returned),
        predictions collected, events kept."""
        results = []
        for action in self.core.take_actions():
            if isinstance(action, Command):
                results.append(self.wire.command(self.vehicle, action))
            elif isinstance(action, Share):
                self.shares.append(action.prediction)
            else:
                self._keep(action)
        return results

    def _keep(self, event: Event) -> None:
        """An event kept; the camera-loss failsafe's hold and touchdown noted."""
        self.events.append(event)
        action = event.fields.get("action") if event.name == "failsafe" else None
        if action == "hold, then descend" and self.hold_m is None:
            self.hold_m = np.array(event.fields["position_m"], dtype=float)
        elif action == "landed and disarmed" and self.touchdown is None:
            self.touchdown = (self.sim.state[quad.P].copy(), self.core.ekf.x[quad.P].copy())

    def done(self, config: InProcessConfig) -> bool:
        """At the goal for ``hover_after_goal_s``, landed and disarmed by the camera-loss failsafe, or
        ``max_time_s`` flown (or waited, never started)."""
        if self.goal is not None:
            return self.core.ekf.time_s - self.core.log.goal_time_s >= config.hover_after_goal_s
        if self.touchdown is not None:
            return True
        return self.flying_s >= config.max_time_s or self.periods * self.sim.camera_period_s > (
            config.max_time_s + MAX_START_S
        )

    def result(self, nees_samples: list[float]) -> FlightResult:
        counts = (self.holds, self.saturated)
        constraint = self.core.config.controller.constraint
        result = flight_result(
            self.mission, self.sim, self.core.ekf, constraint, self.goal, counts, self.cycle_ms, nees_samples
        )
        landing: dict[str, Any] = {}
        if self.touchdown is not None and self.hold_m is not None:
            truth_m, estimate_m = self.touchdown
            landing = dict(
                status=FlightStatus.COLLIDED if result.collisions else FlightStatus.LANDED,
                landed_from_hold_m=float(np.linalg.norm(truth_m[:2] - self.hold_m[:2])),
                touchdown_error_m=float(np.linalg.norm(estimate_m[:2] - truth_m[:2])),
            )
        return replace(result, failsafes=self.core.log.failsafes, **landing)


def fly_in_process(
    mission: Mission,
    physics: PhysicsConfig | None = None,
    controller_config: ControllerConfig | None = None,
    seed: int | None = None,
    *,
    noise_scale: float | None = None,
    config: InProcessConfig = InProcessConfig(),
    observer: Callable[[CycleRecord], None] | None = None,
) -> FlightResult:
    """Fly ``mission`` once in-process through the daemon's flight core and score it from the
    simulator's truth.

    ``physics`` defaults to the mission's start and noise scale with seed 0 (:func:`mission_physics`);
    ``seed`` and ``noise_scale``, when given, replace the physics' own. The simulator and the
    companion both take the vehicle from the airframe ``physics.airframe`` (:func:`params_for`),
    and both use its robot radius. The flown noise scale (``noise_scale`` if given, else the
    physics') is the one the EKF assumes (floored by :func:`companion.estimation.ekf.noise_scale_for`)
    and the one the controller plans for: it replaces the mission's ``noise_scale``, as ``lqgo fly
    --noise-scale`` sends the daemon a mission with it. Once per NEES_PERIOD_S of flight the EKF's
    position-velocity NEES against the simulator's truth is sampled (:func:`nees`). ``observer``, if
    given, sees every mission cycle (:class:`CycleRecord`), outside the timed part of the cycle.
    """
    flight = InProcessVehicle(
        mission,
        flight_physics(mission, physics, seed, noise_scale),
        controller_config,
        camera_lost_after_s=config.camera_lost_after_s,
    )
    nees_samples: list[float] = []
    cycles_per_nees = round(NEES_PERIOD_S / flight.sim.camera_period_s)
    while not flight.done(config):
        period, step, before, items = flight.cycle()
        if step is None:
            continue
        ekf = flight.core.ekf
        if observer:
            observer(
                CycleRecord(
                    len(flight.cycle_ms) - 1,
                    step,
                    period,
                    *before,
                    measurements(items),
                    ekf.x.copy(),
                    ekf.P.copy(),
                    ekf.time_s,
                )
            )
        if len(flight.cycle_ms) % cycles_per_nees == 0:  # the camera sample, so the EKF, is at sim.time_s
            nees_samples.append(nees(ekf.x, ekf.P, flight.sim.state))
    return flight.result(nees_samples)


def flight_result(
    mission: Mission,
    sim: Physics,
    ekf: EKF,
    constraint: str,
    goal: tuple[float, float] | None,
    counts: tuple[int, int],
    cycle_ms: list[float],
    nees_samples: list[float],
) -> FlightResult:
    """The flight's score; ``counts``: (cycles holding, cycles saturated)."""
    time_to_goal_s, truth_m = goal if goal is not None else (None, None)
    reached = truth_m is not None and truth_m < mission.goal_tolerance_m
    if sim.collision_count:
        status = FlightStatus.COLLIDED
    elif goal is None:
        status = FlightStatus.TIMEOUT
    else:
        status = FlightStatus.GOAL_REACHED if reached else FlightStatus.GOAL_MISSED
    return FlightResult(
        mission=mission.name,
        noise_scale=float(sim.config.noise_scale),
        seed=sim.config.seed,
        constraint=constraint,
        goal_reached=reached,
        true_distance_at_goal_m=truth_m,
        time_to_goal_s=time_to_goal_s,
        collisions=sim.collision_count,
        min_clearance_m=float(sim.min_clearance_m),
        final_position_m=tuple(sim.state[quad.P].tolist()),
        hold_cycles=counts[0],
        cycles=len(cycle_ms),
        saturated_cycles=counts[1],
        cycle_ms_median=float(np.median(cycle_ms)),
        cycle_ms_p99=float(np.percentile(cycle_ms, 99)),
        status=status,
        ekf_resets=ekf.counters.resets,
        nees_samples=tuple(nees_samples),
        nees_mean=float(np.mean(nees_samples)) if nees_samples else None,
    )
