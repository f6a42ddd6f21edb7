"""One control cycle of the companion, free of any I/O (Section IV-C and V-A).

Given the EKF's estimate x_hat and covariance P: relinearize about the nearest hover, select
the target furthest along the mission's guiding path outside the LQG-Obstacle (with P as the
initial covariance, so poor sensing grows the obstacle), and compute u = u-bar - L dx + E c.
When no target is safe the vehicle keeps the last safe target for up to ``last_target_s``
(it was verified one cycle ago along a trajectory that has barely changed), then holds the
position where that happened (as the paper's quadrotor hovered at the maze entrance under 5x
noise).

Two product choices go beyond the paper, both measured with ``lqgo batch`` (docs/results.md):
obstacles are grown by ``safety_margin_m`` beyond the robot radius, for the error of the
linearized prediction at speed, and the selector looks at most ``lookahead_m`` along the path
past the estimate's progress, which bounds the speed (the LQR's speed grows with the distance
to its target). ``lookahead_m = None`` and ``safety_margin_m = 0`` are the paper's selector.
The same code runs in the daemon, in ``lqgo batch`` and in the benchmarks; the camera-loss
failsafe (:mod:`companion.control.failsafe`) flies its own paths through the same selector with
``select_along`` and ``control_toward``.

``step`` never raises on a numerical failure of its own cycle (:data:`NUMERICAL_ERRORS`: a failed
Riccati or Kalman solve while relinearizing, a failed prediction or selection, a non-finite
estimate or input): it returns a hold (``ControlStep.fault`` says why), flown with the last good
model toward the fallback target (the last safe target for ``last_target_s``, then the hold
position). The daemon catches anything else (docs/safety.md, "Never die in flight").
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.control.neighbours import (
    STILL_M,
    NeighbourConfig,
    Neighbours,
    SharedPrediction,
    cruise_start_m,
    flat_headings,
    keep_right_path,
)
from companion.control.quadrotor_lqg import QuadrotorLqg, QuadrotorLqgConfig
from companion.geometry import MovingObstacle, MovingSpheres, ObstacleUnion, inflate, vehicle_radius_m
from companion.lqg import GuidingPath, LinearGaussianModel, Selection, select_target, time_grid
from companion.lqg.selector import broad_phase
from companion.models import quadrotor as quad
from companion.models import wind as air
from mission.schema import Mission

Array = NDArray[np.float64]
# Exceptions that mean a cycle's numbers failed (LinAlgError is a ValueError), not a bug in the code.
NUMERICAL_ERRORS = (ArithmeticError, ValueError)
FaultInjector = Callable[[Array, float], None]


def describe_fault(exc: BaseException, limit: int = 160) -> str:
    """``exc`` as one short line: its type and message, cut to ``limit`` characters."""
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def finite(*arrays: Array) -> bool:
    """Whether every value of ``arrays`` is finite: a NaN or inf makes a sum non-finite (so does
    a sum beyond 1e308, which no state of this vehicle comes near); cheaper than np.isfinite."""
    return math.isfinite(sum(float(np.sum(a)) for a in arrays))


def check_estimate(x_hat: Array, P: Array) -> None:
    """Raise FloatingPointError unless the estimate (x_hat, P) is finite."""
    if not finite(x_hat, P):
        raise FloatingPointError("non-finite estimate (x_hat or P)")


@dataclass(frozen=True)
class ControllerConfig:
    constraint: str = "halfspace"
    horizon_s: float = 4.0
    prediction_dt_s: float = 0.05
    goal_speed_mps: float = 0.25  # below this speed within tolerance of the goal: "reached"
    safety_margin_m: float = 0.05  # obstacles grow by robot radius + this (model error at speed)
    lookahead_m: float | None = 2.0  # path considered past the estimate's progress (None: all)
    last_target_s: float = 1.0  # with no safe target, keep the last safe one this long, then hold
    # keep the predicted body rates and thrust within the vehicle's limits with probability 1 - p_bar
    # (select_target's input_limits: the paper's other future work; docs/results.md)
    input_limits: bool = False
    lqg: QuadrotorLqgConfig = field(default_factory=QuadrotorLqgConfig)
    # other vehicles' shared predictions as moving obstacles, and the keep-right rule (neighbours.py)
    neighbours: NeighbourConfig = field(default_factory=NeighbourConfig)
    share_every: int = 4  # a shared prediction keeps every this many grid times (0.2 s), and t = 0
    # Test hook, None in flight: called as fault_injector(x_hat, time_s) before each relinearization;
    # an exception it raises is a failed relinearization (tests/test_controller_fault.py).
    fault_injector: FaultInjector | None = None


@dataclass(frozen=True)
class ControlStep:
    """The outcome of one cycle: u = [w* (FLU, rad/s), phi* (N)] and why."""

    u: Array
    target: Array
    selection: Selection
    holding: bool
    progress_m: float  # arc length of the path point nearest the estimate
    relinearize_ms: float  # nearest hover, A, B, H and, on a cache miss, the gains
    select_ms: float  # selection along the path (prediction excluded)
    predict_ms: float = 0.0  # closed-loop prediction (Eq. 22-24): ~0 unless the model is new
    fault: str | None = None  # why this cycle failed and is a hold (describe_fault); None: a normal cycle
    saturated: bool = False  # u-bar - L dx + E c was outside the vehicle's limits: u is it clamped
    waiting: bool = False  # another vehicle near, and held short of the way (shared: neighbours.py)


class LqgObstacleController:
    """Flies one mission: relinearize, select, control."""

    def __init__(
        self,
        mission: Mission,
        params: quad.QuadrotorParams,
        config: ControllerConfig | None = None,
        start_yaw_rad: float = 0.0,
    ) -> None:
        if mission.dim != 3:
            raise ValueError(f"the quadrotor flies 3-D missions; {mission.name!r} is {mission.dim}-D")
        self.mission = mission
        self.config = config or ControllerConfig()
        import companion.lqg.boxes  # noqa: F401  compiled: loaded here, not in the first cycle
        import companion.lqg.spheres  # noqa: F401  nor in the first that meets a sphere

        self._robot_radius_m = vehicle_radius_m(mission.world.robot_radius_m, params.robot_radius_m)
        grown_m = self._grown_m = self._robot_radius_m + self.config.safety_margin_m
        self.obstacles = ObstacleUnion.of(inflate(mission.world.obstacles, grown_m), dim=3)
        # the world's moving obstacles, grown the same (their trajectories' clock: vehicle time)
        self.moving: tuple[MovingObstacle, ...] = tuple(o.inflated(grown_m) for o in mission.world.moving)
        self.guide = GuidingPath.of(mission.path, 3)
        self.lqg = QuadrotorLqg(params, mission.noise_scale, self.config.lqg)
        self._times = time_grid(self.config.horizon_s, self.config.prediction_dt_s)
        self._hold: Array | None = None
        self._last_safe: tuple[Array, float] | None = None  # (target, estimate's time) of the last safe pick
        # The model at the path's start, at the heading the vehicle has there (``start_yaw_rad``, rad
        # counter-clockwise from east): a mission this controller cannot linearize is refused, and a
        # hold always has a last good model (updated by every relinearization that succeeds); built
        # at another heading, a hold before the first relinearization would fly wrong tilt gains
        start = air.hover_state(self.path_point(0.0), start_yaw_rad, params, self.config.lqg.states)
        self._good: tuple[LinearGaussianModel, Array] = self.lqg.model_for(start)
        self._last_x = start  # the last finite estimate, for a hold from a non-finite one
        self._lane_until_s = -math.inf  # keep right until this vehicle time (neighbours.py)
        self._yielding: frozenset[int] = frozenset()  # the vehicles this one backs off for
        self._still_since: dict[int, float] = {}  # neighbours waiting and still: since when (their stamps)
        self._waited = False  # whether the cycle before was waiting (ControlStep.waiting)
        self._no_room_since_s: float | None = None  # backing off with no room behind it since (vehicle time)
        self._making_room: frozenset[int] = frozenset()  # vehicles of lower id going back for this one
        self._headings = flat_headings(self.guide)  # "ahead" along each segment of the path
        # the guiding path's keep-right lane, narrowed where it would run into a wall
        self._keep_right = keep_right_path(self.guide, self.obstacles, self.config.neighbours.keep_right_m)
        # how far back a vehicle backing off may go along each (the top of its take-off)
        self._cruise_start_m = {
            False: cruise_start_m(self.guide),
            True: cruise_start_m(self.guide, self._keep_right),
        }
        # what the first cycle would build otherwise, here (a daemon builds controllers off its loop)
        self._good[0].prediction(self._times)
        broad_phase(self.obstacles)

    # ----- the guiding path -----------------------------------------------------------------
    @property
    def path_length_m(self) -> float:
        """Arc length of the mission's guiding path (m)."""
        return self.guide.length

    def progress_m(self, position: ArrayLike) -> float:
        """Arc length of the guiding path's point nearest ``position`` (m)."""
        return self.guide.project(position)

    def path_point(self, s_m: float) -> Array:
        """The guiding path's point at arc length ``s_m`` (clamped to the path)."""
        return self.guide.point_at(s_m)

    def path_section(self, start_m: float, end_m: float) -> Array:
        """The guiding path from arc length ``start_m`` to ``end_m`` (:meth:`GuidingPath.section`)."""
        return self.guide.section(start_m, end_m)

    # ----- the world ------------------------------------------------------------------------
    @property
    def robot_radius_m(self) -> float:
        """The radius of the sphere the vehicle is planned as (m)."""
        return self._robot_radius_m

    def clearance_m(self, position: Array, time_s: float = 0.0) -> float:
        """Distance from a position to the nearest configuration-space obstacle (m), the moving ones
        at their mean positions at vehicle time ``time_s``."""
        every = [o.placed(time_s) for o in self.moving]
        if len(self.obstacles):
            every.append(self.obstacles)
        return min((float(o.signed_distance(position[None])[0]) for o in every), default=float("inf"))

    def cache_stats(self) -> dict[str, int]:
        """Hits and misses of the linearized-model cache, and the cells prewarmed."""
        return {"hits": self.lqg.hits, "misses": self.lqg.misses, "prewarmed": self.lqg.prewarmed}

    def cells_along_path(self, yaw_rad: float, margin_cells: int = 1) -> list[tuple[int, int, int, int]]:
        """The model cache's keys a flight along the guiding path can reach at heading ``yaw_rad``:
        every cell the path crosses (sampled every half cell) and those within ``margin_cells`` of
        it, in the order the path reaches them."""
        lqg, span = self.lqg, range(-margin_cells, margin_cells + 1)
        offsets = sorted(itertools.product(span, repeat=3), key=lambda o: sum(map(abs, o)))  # nearest first
        keys: dict[tuple[int, int, int, int], None] = {}
        for s_m in np.arange(0.0, self.path_length_m + 1e-9, lqg.config.position_step_m / 2):
            hover = air.hover_state(self.path_point(s_m), yaw_rad, lqg.params, lqg.config.states)
            yaw_bin, *cell = lqg.steady_state(hover)[1]
            for offset in offsets:
                keys.setdefault((yaw_bin, *(c + o for c, o in zip(cell, offset))), None)
        return list(keys)

    @property
    def prediction_times(self) -> Array:
        """The closed-loop prediction's grid (s): 0 < t <= ``horizon_s`` every ``prediction_dt_s``."""
        return self._times

    def prewarm(self, yaw_rad: float = 0.0, stop: threading.Event | None = None) -> int:
        """Build the models (and their predictions) of :meth:`cells_along_path` ahead of need, until
        ``stop`` is set: then a flight along the path meets no cache miss. The cells built."""
        return self.lqg.prewarm(self.cells_along_path(yaw_rad), self._times, stop)

    # ----- control --------------------------------------------------------------------------
    def step(
        self, x_hat: Array, P: Array, time_s: float = 0.0, neighbours: Sequence[SharedPrediction] = ()
    ) -> ControlStep:
        """One cycle for the estimate (x_hat, P) taken at vehicle time ``time_s``, other vehicles'
        latest ``neighbours`` predictions as moving obstacles; on a numerical failure a hold flown
        with the last good model (``fault`` set), never an exception."""
        try:
            return self._step(x_hat, P, time_s, neighbours)
        except NUMERICAL_ERRORS as exc:
            return self.hold(x_hat, time_s, describe_fault(exc))

    def hold(self, x_hat: Array, time_s: float, fault: str, target: Array | None = None) -> ControlStep:
        """A hold for a failed cycle, flown with the last good model from x_hat (the last finite
        estimate if x_hat is not): toward ``target`` if given, else the last safe target for
        ``last_target_s``, then the hold position. u is finite and within the limits."""
        x = x_hat if finite(x_hat) else self._last_x
        if target is None:
            target = self._fallback(None, x, time_s)
        model, x_bar = self._good
        u = self.lqg.control(model, self.lqg.deviation(x, x_bar), target)
        if not finite(u):
            u = self.lqg.u_bar.copy()  # level hover thrust, no rates: finite whatever failed
        no_pick = Selection(
            target=target,
            path_param=math.nan,
            safe=False,
            constraint=self.config.constraint,
            mode="continuous",
            blocked=np.zeros((0, 2)),
        )
        return ControlStep(
            u=u,
            target=target,
            selection=no_pick,
            holding=True,
            progress_m=self.progress_m(x[quad.P]),
            relinearize_ms=0.0,
            select_ms=0.0,
            fault=fault,
        )

    def _step(
        self, x_hat: Array, P: Array, time_s: float, neighbours: Sequence[SharedPrediction]
    ) -> ControlStep:
        """The cycle itself; raises on a numerical failure (see ``step``)."""
        check_estimate(x_hat, P)
        self._last_x = np.array(x_hat, dtype=float)
        t0 = time.perf_counter()
        if self.config.fault_injector is not None:
            self.config.fault_injector(x_hat, time_s)
        model, dx = self._linearize(x_hat)
        t1 = time.perf_counter()
        model.prediction(self._times)  # cached per model; select_target reuses it
        t2 = time.perf_counter()
        progress = self.progress_m(x_hat[quad.P])
        near = Neighbours.of(neighbours)
        others = near.obstacles(self.mission.vehicle, time_s, self._grown_m, self.config.neighbours)
        path, along_m, in_lane = self._path(x_hat[quad.P], progress, time_s, near)
        sel = self._select(model, dx, P, path, time_s, others)
        t3 = time.perf_counter()
        self._room_behind(sel, time_s)
        if sel.safe:
            target = self._fallback(sel.target, x_hat, time_s)
        else:  # at its goal a vehicle holds, parked: the others go by it
            evade = None if self._at_end(progress) else self._evade(model, dx, P, x_hat[quad.P], time_s, near)
            target = evade if evade is not None else self._fallback(None, x_hat, time_s)
        u, saturated = self._control(model, dx, target)
        self._waited = self._waiting(sel, along_m, in_lane, x_hat[quad.P], time_s, near)
        return ControlStep(
            u=u,
            saturated=saturated,
            waiting=self._waited,
            target=target,
            selection=sel,
            holding=not sel.safe,
            progress_m=progress,
            relinearize_ms=1e3 * (t1 - t0),
            select_ms=1e3 * (t3 - t2),
            predict_ms=1e3 * (t2 - t1),
        )

    def select_along(
        self, x_hat: Array, P: Array, time_s: float, vertices: ArrayLike, lookahead_m: float | None = None
    ) -> Selection:
        """The furthest target along the polyline ``vertices`` outside the LQG-Obstacle of
        (x_hat, P) at vehicle time ``time_s``, at most ``lookahead_m`` past the estimate's progress
        along it (None: all)."""
        path = GuidingPath.of(vertices, 3)
        if lookahead_m is not None:
            path = path.until(path.project(x_hat[quad.P]) + lookahead_m)
        model, dx = self._linearize(x_hat)
        return self._select(model, dx, P, path, time_s)

    def control_toward(self, x_hat: Array, target: Array) -> Array:
        """u steering the estimate x_hat to ``target`` (Eq. 19 about the nearest hover)."""
        model, dx = self._linearize(x_hat)
        return self._control(model, dx, target)[0]

    def predicted(self, x_hat: Array, P: Array, target: Array) -> tuple[Array, Array, Array]:
        """The closed-loop prediction toward ``target`` from the estimate (x_hat, P), with the last
        good model (Eq. 22-24): the grid's times (s after x_hat's), the mean configurations
        a(t) + C~G(t) c (T, 3, m) and their covariances S(t) (T, 3, 3, m^2)."""
        model, x_bar = self._good
        prediction = model.prediction(self._times)
        mean = prediction.mean_offset(self.lqg.deviation(x_hat, x_bar)) + prediction.CG @ target
        return self._times, mean, prediction.position_cov(self.lqg.model_cov(P))

    def at_goal(self, x_hat: Array, P: Array) -> bool:
        """Nearly still, and within the goal tolerance even 3 standard deviations off the estimate
        (never for a non-finite estimate)."""
        if not finite(x_hat, P):
            return False
        sigma_m = float(np.sqrt(np.linalg.eigvalsh(P[quad.P, quad.P])[-1]))
        distance_m = float(np.linalg.norm(x_hat[quad.P] - self.mission.goal))
        near = distance_m + 3.0 * sigma_m < self.mission.goal_tolerance_m
        return bool(near and np.linalg.norm(x_hat[quad.V]) < self.config.goal_speed_mps)

    def _linearize(self, x_hat: Array) -> tuple[LinearGaussianModel, Array]:
        """The model at the nearest hover of x_hat (now the last good one), and the state deviation
        from that hover."""
        model, x_bar = self._good = self.lqg.model_for(x_hat)
        return model, self.lqg.deviation(x_hat, x_bar)

    def _control(self, model: LinearGaussianModel, dx: Array, target: Array) -> tuple[Array, bool]:
        """u = u-bar - L dx + E c within the limits, and whether it was clamped; FloatingPointError
        if it is not finite."""
        u, saturated = self.lqg.setpoint(model, dx, target)
        if not finite(u):
            raise FloatingPointError("non-finite input u")
        return u, saturated

    def _path(
        self, position: Array, progress_m: float, time_s: float, neighbours: Neighbours
    ) -> tuple[GuidingPath, float, bool]:
        """What this cycle selects along (neighbours.py): the guiding path, or, while another
        vehicle is near ahead (and ``keep_right_hold_s`` after) and this one is not at the path's
        end (:meth:`_at_end`), its keep-right lane; up to ``lookahead_m`` past the estimate's
        progress along it, or, backing off (:meth:`_backing_off_for`: for vehicles of lower id, or,
        waiting the cycle before, for one of higher id that is boxed in), its way back from where it
        is to ``back_off_m`` behind (not below the top of the take-off), so that the furthest safe
        target is the furthest back. With the progress along it (m), and whether in the lane."""
        rule, at_end = self.config.neighbours, self._at_end(progress_m)
        heading = self._headings[self.guide.segment_at(progress_m)]
        ruled = len(neighbours) > 0 and bool(heading.any()) and not at_end
        if ruled and neighbours.encountered(position, heading, rule.encounter_m):
            self._lane_until_s = time_s + rule.keep_right_hold_s
        in_lane = time_s <= self._lane_until_s and not at_end
        path = self._keep_right if in_lane else self.guide
        along_m = path.project(position) if in_lane else progress_m
        self._yielding = self._backing_off_for(position, heading, time_s, neighbours, ruled)
        if self._yielding:  # the way back, nearest first: the selection takes the furthest back that is safe
            back_m = max(along_m - rule.back_off_m, self._cruise_start_m[in_lane])
            return GuidingPath.of(path.section(along_m, back_m), 3), along_m, in_lane
        lookahead_m = self.config.lookahead_m
        return (path if lookahead_m is None else path.until(along_m + lookahead_m)), along_m, in_lane

    def _backing_off_for(
        self, position: Array, heading: Array, time_s: float, neighbours: Neighbours, ruled: bool
    ) -> frozenset[int]:
        """The vehicles this one backs off for this cycle (``Neighbours.yielding_to``), the rules'
        memory kept: who has been waiting and still since when, and, once this one has had no room
        behind it for ``boxed_in_s``, who of lower id goes back to make room for it (and still does).
        None where the rules do not apply (``ruled`` false), and nothing remembered."""
        if not ruled:
            self._still_since, self._making_room = {}, frozenset()
            return frozenset()
        rule, vehicle = self.config.neighbours, self.mission.vehicle
        self._still_since = neighbours.still_waiting(self._still_since)
        boxed_in = neighbours.boxed_in(vehicle, self._still_since, rule) if self._waited else frozenset()
        no_room = self._no_room_since_s is not None and time_s - self._no_room_since_s >= rule.boxed_in_s
        going_back = neighbours.going_back(vehicle, position, heading, time_s, rule)
        self._making_room = going_back if no_room else going_back & self._making_room
        return neighbours.yielding_to(
            vehicle, position, heading, time_s, rule, self._yielding, boxed_in, self._making_room
        )

    def _room_behind(self, selection: Selection, time_s: float) -> None:
        """Keep when this vehicle began backing off with no room behind it (no safe target on its
        way back, or none ``STILL_M`` back of where it is); None while it has room, or is not
        backing off."""
        no_room = bool(self._yielding) and (not selection.safe or selection.path_param < STILL_M)
        if not no_room:
            self._no_room_since_s = None
        elif self._no_room_since_s is None:
            self._no_room_since_s = time_s

    def _at_end(self, progress_m: float) -> bool:
        """Whether ``progress_m`` is within the goal tolerance of the guiding path's end: there a
        vehicle neither keeps right, nor waits, nor backs off, nor gets away from others (it stays
        on its goal, parked, for the others to go by)."""
        return progress_m > self.path_length_m - self.mission.goal_tolerance_m

    def _waiting(
        self,
        selection: Selection,
        along_m: float,
        in_lane: bool,
        position: Array,
        time_s: float,
        neighbours: Neighbours,
    ) -> bool:
        """In the lane (so another vehicle near, and short of the path's end), and backing off, or
        the target less than ``wait_m`` ahead along the selection's path (or none safe); never with
        a silent vehicle near (neighbours.py)."""
        rule = self.config.neighbours
        if not in_lane or neighbours.silent_near(position, time_s, rule):
            return False
        return bool(self._yielding) or not selection.safe or selection.path_param < along_m + rule.wait_m

    def shared_prediction(
        self, vehicle_id: int, x_hat: Array, P: Array, target: Array, time_s: float, waiting: bool = False
    ) -> SharedPrediction:
        """What this vehicle tells the others (neighbours.py): its prediction toward ``target``
        from the estimate (x_hat, P) at vehicle time ``time_s``, every ``share_every`` grid times,
        and whether it is ``waiting`` (:attr:`ControlStep.waiting`)."""
        times, mean, cov = self.predicted(x_hat, P, target)
        keep = slice(self.config.share_every - 1, None, self.config.share_every)
        return SharedPrediction(
            vehicle=vehicle_id,
            time_s=float(time_s),
            radius_m=self.robot_radius_m,
            times_s=np.concatenate([[0.0], times[keep]]),
            mean_m=np.vstack([x_hat[quad.P][None], mean[keep]]),
            cov_m2=np.concatenate([P[quad.P, quad.P][None], cov[keep]]),
            waiting=waiting,
        )

    def _select(
        self,
        model: LinearGaussianModel,
        dx: Array,
        P: Array,
        path: ArrayLike | GuidingPath,
        time_s: float,
        others: tuple[MovingSpheres, ...] = (),
    ) -> Selection:
        config = self.config
        return select_target(
            model,
            dx,
            path,
            self.obstacles,
            self.mission.p_bar,
            config.horizon_s,
            config.constraint,
            dt=config.prediction_dt_s,
            P0=self.lqg.model_cov(P),
            input_limits=self.lqg.input_limits(dx) if config.input_limits else None,
            moving=self.moving + others,
            time_s=time_s,
        )

    def _evade(
        self,
        model: LinearGaussianModel,
        dx: Array,
        P: Array,
        position: Array,
        time_s: float,
        near: Neighbours,
    ) -> Array | None:
        """With no safe target and other vehicles within ``evade_m`` of touching: the furthest point
        up to ``evade_m`` straight away from them (:meth:`Neighbours.away`, horizontally), inside
        the world's bounds, that is safe from the walls and the world's moving obstacles (the other
        vehicles left out: they are what it is getting away from); None if there is none, or no
        vehicle that near."""
        rule, world = self.config.neighbours, self.mission.world
        away = near.away(position, self._grown_m + rule.evade_m)
        if away is None:
            return None
        end = position + rule.evade_m * np.append(away, 0.0)
        r = self._robot_radius_m
        end = np.clip(end, np.asarray(world.bounds_lo) + r, np.asarray(world.bounds_hi) - r)
        selection = self._select(model, dx, P, GuidingPath.of([position, end], 3), time_s)
        return selection.target if selection.safe else None

    def estimate_jumped(self) -> None:
        """The estimate was reset (the autopilot's estimator reset, ODOMETRY's ``reset_counter``): the
        last safe target and the hold point were picked in the estimate before the jump, so neither
        is flown again; the next cycle selects afresh from the new estimate."""
        self._hold, self._last_safe = None, None

    def _fallback(self, safe_target: Array | None, x_hat: Array, time_s: float) -> Array:
        """``safe_target`` if there is one; else the last safe one (for a while); else hold."""
        if safe_target is not None:
            self._hold, self._last_safe = None, (safe_target, time_s)
            return safe_target
        if self._last_safe is not None and time_s - self._last_safe[1] <= self.config.last_target_s:
            return self._last_safe[0]
        if self._hold is None:
            self._hold = x_hat[quad.P].copy()
        return self._hold
