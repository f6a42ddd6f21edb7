"""One control cycle of the companion, free of any I/O (Section IV-C and V-A).

Given the EKF's estimate x_hat and covariance P: relinearize about the nearest hover, select
the target furthest along the mission's guiding path outside the LQG-Obstacle (with P as the
initial covariance, so poor sensing grows the obstacle), and compute u = u-bar - L dx + E c.
When no target is safe the vehicle holds the position where that happened (as the paper's
quadrotor hovered at the maze entrance under 5x noise). The same code runs in the daemon, in
``lqgo batch`` and in the benchmarks.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.geometry import ObstacleUnion
from companion.lqg import GuidingPath, Selection, select_target
from companion.models import quadrotor as quad
from companion.quadrotor_lqg import QuadrotorLqg, QuadrotorLqgConfig
from mission.schema import Mission

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ControllerConfig:
    constraint: str = "halfspace"
    horizon_s: float = 4.0
    prediction_dt_s: float = 0.05
    goal_speed_mps: float = 0.25  # below this speed within tolerance of the goal: "reached"
    lqg: QuadrotorLqgConfig = field(default_factory=QuadrotorLqgConfig)


@dataclass(frozen=True)
class ControlStep:
    """The outcome of one cycle: u = [w* (FLU, rad/s), phi* (N)] and why."""

    u: Array
    target: Array
    selection: Selection
    holding: bool
    progress_m: float  # arc length of the path point nearest the estimate
    relinearize_ms: float
    select_ms: float


class LqgObstacleController:
    """Flies one mission: relinearize, select, control."""

    def __init__(self, mission: Mission, params: quad.QuadrotorParams, cfg: ControllerConfig | None = None):
        if mission.dim != 3:
            raise ValueError(f"the quadrotor flies 3-D missions; {mission.name!r} is {mission.dim}-D")
        self.mission = mission
        self.cfg = cfg or ControllerConfig()
        self.obstacles = ObstacleUnion.of(mission.world.configuration_obstacles(), dim=3)
        self.guide = GuidingPath.of(mission.path, 3)
        self.lqg = QuadrotorLqg(params, mission.noise_scale, self.cfg.lqg)
        self._hold: Array | None = None

    def step(self, x_hat: Array, P: Array) -> ControlStep:
        t0 = time.perf_counter()
        model, x_bar = self.lqg.model_for(x_hat)
        dx = self.lqg.deviation(x_hat, x_bar)
        t1 = time.perf_counter()
        sel = select_target(model, dx, self.guide.vertices, self.obstacles, self.mission.p_bar,
                            self.cfg.horizon_s, self.cfg.constraint, dt=self.cfg.prediction_dt_s, P0=P)
        t2 = time.perf_counter()
        if sel.safe:
            self._hold, target = None, sel.target
        else:
            if self._hold is None:
                self._hold = x_hat[quad.P].copy()
            target = self._hold
        u = self.lqg.control(model, dx, target)
        return ControlStep(u=u, target=target, selection=sel, holding=not sel.safe,
                           progress_m=self.guide.project(x_hat[quad.P]),
                           relinearize_ms=1e3 * (t1 - t0), select_ms=1e3 * (t2 - t1))

    def at_goal(self, x_hat: Array, P: Array) -> bool:
        """Nearly still, and within the goal tolerance even 3 standard deviations off the estimate."""
        sigma_m = float(np.sqrt(np.linalg.eigvalsh(P[quad.P, quad.P])[-1]))
        distance_m = float(np.linalg.norm(x_hat[quad.P] - self.mission.goal))
        near = distance_m + 3.0 * sigma_m < self.mission.goal_tolerance_m
        return bool(near and np.linalg.norm(x_hat[quad.V]) < self.cfg.goal_speed_mps)

    def clearance_m(self, position: Array) -> float:
        """Distance from a position to the nearest configuration-space obstacle (m)."""
        return float(self.obstacles.signed_distance(position[None])[0]) if len(self.obstacles) else float("inf")
