"""One in-process flight: the simulator, the EKF and the controller in lock-step, no sockets.

As rotorpy's ``simulate()``, :func:`fly_in_process` wires the same physics
(a :class:`sim_vehicle.physics.Physics` backend) to the same companion code
(:class:`companion.estimation.ekf.EKF`, :class:`companion.control.controller.LqgObstacleController`)
as a real flight, one control cycle per camera period (1/30 s):

1. the controller turns the estimate (x_hat, P) into u = [w* (FLU, rad/s), phi* (N)]: relinearize
   about the nearest hover (Eq. 28-29), select the target outside the LQG-Obstacle along the
   guiding path (Section V-A, Eq. 25) and u = u_bar - L dx + E c (Eq. 19);
2. the simulator steps one camera period under u (``Physics.step_period``);
3. that period's IMU samples, then its camera sample, update the EKF with u held (Eq. 26-27), in
   the order the daemon processes them.

The companion side sees only the sensor samples (and, to start its EKF, the heading the autopilot
reports, as the daemon reads it from ATTITUDE); the simulator's truth is read only to score the
flight and the estimator's honesty (its NEES, :func:`nees`, once per second of flight).
``lqgo batch`` flies it over many seeds; ``lqgo bench`` records its cycles through ``observer`` and
replays them timed.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, fields, replace
from typing import Any, Callable, NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import ControllerConfig, ControlStep, LqgObstacleController
from companion.estimation.ekf import EKF, EkfConfig, noise_scale_for
from companion.link import CameraMeasurement, ImuMeasurement
from companion.models import quadrotor as quad
from companion.models.airframe import Airframe, load_airframe
from mission.schema import Mission
from sim_vehicle.physics import PeriodResult, Physics, PhysicsConfig, make_physics

Array = NDArray[np.float64]

NEES_PERIOD_S = 1.0  # flight time between two NEES samples: t = 1, 2, ... s after take-off
# Position and velocity (quad.P, quad.V): the covariance the LQG-Obstacle's chance constraint uses.
NEES_STATES = slice(quad.P.start, quad.V.stop)
NEES_DOF = NEES_STATES.stop - NEES_STATES.start


@dataclass(frozen=True)
class InProcessConfig:
    """How long an in-process flight lasts (simulated time throughout)."""

    max_time_s: float = 60.0  # from take-off; a flight still going then ends as it stands
    hover_after_goal_s: float = 1.0  # flying on after the controller declares the goal
    idle_periods: int = 10  # camera periods on the floor before take-off, as the daemon streams them


class FlightStatus(enum.Enum):
    """How an in-process flight ended, judged from the simulator's truth: the first that applies."""

    COLLIDED = "collided"  # the vehicle touched an obstacle, whatever happened after
    GOAL_REACHED = "goal_reached"  # the controller declared the goal with the truth within its tolerance
    GOAL_MISSED = "goal_missed"  # the controller declared the goal; the truth was outside the tolerance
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


def measurements(period: PeriodResult) -> tuple[Measurement, ...]:
    """A camera period's samples in the daemon's order, IMU then camera, with z laid out as the
    link's measurements lay it out (:mod:`companion.link`)."""
    imu = [
        Measurement(
            s.time_s,
            *ImuMeasurement(
                _usec(s.time_s), s.accel_flu_mps2, s.mag_flu_gauss, s.gyro_flu_radps, s.altitude_m
            ).observation(),
        )
        for s in period.imu
    ]
    cam = period.camera
    camera = CameraMeasurement(_usec(cam.time_s), cam.b, cam.rho_rad)
    return (*imu, Measurement(cam.time_s, *camera.observation()))


def nees(x_hat: Array, P: Array, x_true: Array) -> float:
    """The normalized estimation error squared of position and velocity (Bar-Shalom, Li and
    Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, Sec. 5.4.2):
    eps = e^T P_pv^-1 e with e = x_hat[0:6] - x_true[0:6] and P_pv = P[0:6, 0:6]. For a consistent
    filter eps is chi-square with NEES_DOF = 6 degrees of freedom (mean 6). ``x_hat`` and ``P`` may
    carry the wind state after the paper's 13; ``x_true`` is the paper's 13-D state."""
    e = x_hat[NEES_STATES] - x_true[NEES_STATES]
    return float(e @ np.linalg.solve(P[NEES_STATES, NEES_STATES], e))


def _usec(time_s: float) -> int:
    return int(round(time_s * 1e6))


def feed_ekf(ekf: EKF, samples: tuple[Measurement, ...], u: Array) -> None:
    """One camera period's measurements into the EKF, in order, with the input flown ``u``."""
    for sample in samples:
        ekf.process(*sample, u)


def flight_physics(
    mission: Mission, physics: PhysicsConfig | None, seed: int | None, noise_scale: float | None
) -> PhysicsConfig:
    """The simulator a flight of ``mission`` uses: ``physics`` (default: the mission's own), with
    ``seed`` and ``noise_scale`` replaced where given."""
    base = physics or mission_physics(mission)
    given = {"seed": seed, "noise_scale": noise_scale}
    return replace(base, **{name: value for name, value in given.items() if value is not None})


def start_estimator(sim: Physics, idle_periods: int, ekf_config: EkfConfig) -> EKF:
    """The EKF as the daemon starts it: at the first camera fix (height from the altimeter), with
    the heading the autopilot reports, then ``idle_periods`` camera periods on the floor at u = 0."""
    u = np.zeros(quad.N_INPUT)
    first = sim.step_period(u)
    yaw_rad = quad.yaw_of(first.truth[-1].state[quad.R])  # what the simulated autopilot's ATTITUDE says
    ekf = EKF.from_camera(
        first.camera.b,
        first.camera.rho_rad,
        yaw_rad,
        sim.params,
        noise_scale_for(sim.noise_scale),
        time_s=first.camera.time_s,
        altitude_m=first.imu[-1].altitude_m,
        config=ekf_config,
    )
    for _ in range(idle_periods):
        feed_ekf(ekf, measurements(sim.step_period(u)), u)
    return ekf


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
    """Fly ``mission`` once in-process and score it from the simulator's truth.

    ``physics`` defaults to the mission's start and noise scale with seed 0 (:func:`mission_physics`);
    ``seed`` and ``noise_scale``, when given, replace the physics' own. The simulator and the
    companion both take the vehicle from the airframe ``physics.airframe`` (:func:`params_for`),
    and both use its robot radius. The flown noise scale (``noise_scale`` if given, else the
    physics') is the one the EKF assumes (floored by :func:`companion.estimation.ekf.noise_scale_for`)
    and the one the controller plans for: it replaces the mission's ``noise_scale``, as ``lqgo fly
    --noise-scale`` sends the daemon a mission with it. Once per NEES_PERIOD_S of flight the EKF's
    position-velocity NEES against the simulator's truth is sampled (:func:`nees`). ``observer``, if
    given, sees every control cycle (:class:`CycleRecord`), outside the timed part of the cycle.
    """
    physics = flight_physics(mission, physics, seed, noise_scale)
    params = params_for(mission, load_airframe(physics.airframe))
    world = replace(mission.world, robot_radius_m=params.robot_radius_m)
    mission = replace(mission, world=world, noise_scale=physics.noise_scale)
    sim = make_physics(params, mission.world, physics)
    controller = LqgObstacleController(mission, sim.params, controller_config)
    ekf = start_estimator(sim, config.idle_periods, EkfConfig(wind=controller.config.lqg.wind))
    cycle_ms: list[float] = []
    holds = saturated = 0
    goal: tuple[float, float] | None = None  # (time to goal, true distance to it) when declared
    nees_samples: list[float] = []
    cycles_per_nees = round(NEES_PERIOD_S / sim.camera_period_s)
    start_s = sim.time_s
    while sim.time_s - start_s < config.max_time_s:
        t0 = time.perf_counter()
        step = controller.step(ekf.x, ekf.P, ekf.time_s)
        t1 = time.perf_counter()
        period = sim.step_period(step.u)
        before = (ekf.x.copy(), ekf.P.copy(), ekf.time_s) if observer else None
        t2 = time.perf_counter()
        samples = measurements(period)
        feed_ekf(ekf, samples, step.u)
        cycle_ms.append(1e3 * (time.perf_counter() - t2 + t1 - t0))  # the companion's work only
        holds += step.holding
        saturated += step.saturated
        if observer:
            observer(
                CycleRecord(
                    len(cycle_ms) - 1, step, period, *before, samples, ekf.x.copy(), ekf.P.copy(), ekf.time_s
                )
            )
        if len(cycle_ms) % cycles_per_nees == 0:  # the camera sample, so the EKF, is at sim.time_s
            nees_samples.append(nees(ekf.x, ekf.P, sim.state))
        if goal is None and controller.at_goal(ekf.x, ekf.P):
            goal = (sim.time_s - start_s, float(np.linalg.norm(sim.state[quad.P] - mission.goal)))
        if goal is not None and sim.time_s - start_s - goal[0] >= config.hover_after_goal_s:
            break
    return flight_result(
        mission, sim, ekf, controller.config.constraint, goal, (holds, saturated), cycle_ms, nees_samples
    )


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
