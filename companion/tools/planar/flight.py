"""Closed-loop LQG-Obstacle navigation of a linear robot (Figs. 3 and 5 of the paper).

Each control period the selector picks the target c furthest along the guiding path outside
the LQG-Obstacle of the current estimate, and u = -L x_hat + E c (Eq. 19) is held for the
period. When no target is safe the robot holds the position where that happened. The plant is
the exact zero-order-hold discretization of Eq. 14 (Van Loan); the estimate is a discrete
Kalman filter on samples z = H x + n with covariance N / dt (the sampled form of the continuous
sensor noise density N). With ``noisy=False`` plant and sensors are noise free: the
maximum-likelihood execution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.geometry import Obstacle, ObstacleUnion
from companion.lqg import LinearGaussianModel, psd_factor, select_target, van_loan
from companion.lqg.path import GuidingPath

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PlanarFlightConfig:
    p_bar: float = 0.01
    constraint: str = "ellipsoid"
    horizon_s: float = 4.0
    prediction_dt_s: float = 0.05
    control_dt_s: float = 1.0 / 30.0
    max_duration_s: float = 30.0
    goal_tolerance_m: float = 0.1
    noisy: bool = True
    seed: int = 0


@dataclass(frozen=True)
class FlightTrace:
    times_s: Array  # (k,)
    x: Array  # (k, n) true states
    x_hat: Array  # (k, n) estimates
    targets: Array  # (k, c) targets flown to (the latched hold position while none is safe)
    safe: NDArray[np.bool_]  # (k,) whether the selection was safe
    select_ms: Array  # (k,) wall time of each select_target call
    goal_reached: bool
    min_clearance_m: float  # true configuration to the nearest configuration-space obstacle

    @property
    def time_to_goal_s(self) -> float:
        return float(self.times_s[-1]) if self.goal_reached else float("nan")


def fly_planar(
    model: LinearGaussianModel, x0: Array, path: Array, obstacles: list[Obstacle], config: PlanarFlightConfig
) -> FlightTrace:
    """Fly from the true state ``x0`` (estimate starts equal) along ``path`` until the goal."""
    rng = np.random.default_rng(config.seed)
    dt = config.control_dt_s
    Ad, Bd, Qd = van_loan(model.A, model.B, model.M, dt)
    Rz = model.N / dt
    n = model.n
    union = ObstacleUnion.of(obstacles, dim=model.c)
    goal = GuidingPath.of(path, model.c).vertices[-1]
    x, x_hat = np.array(x0, dtype=float), np.array(x0, dtype=float)
    P = model.kalman[1].copy() if config.noisy else np.zeros((n, n))
    q_factor, r_factor = psd_factor(Qd), psd_factor(Rz)
    rows: list[tuple] = []
    reached = False
    hold: Array | None = None  # latched hold position while no target is safe
    for k in range(int(round(config.max_duration_s / dt)) + 1):
        start = time.perf_counter()
        sel = select_target(
            model,
            x_hat,
            path,
            union,
            config.p_bar,
            config.horizon_s,
            config.constraint,
            dt=config.prediction_dt_s,
        )
        ms = 1e3 * (time.perf_counter() - start)
        if sel.safe:
            hold, target = None, sel.target
        else:
            hold = sel.target if hold is None else hold
            target = hold
        rows.append((k * dt, x.copy(), x_hat.copy(), target, sel.safe, ms))
        if np.linalg.norm(model.C @ x - goal) < config.goal_tolerance_m:
            reached = True
            break
        u = model.control(x_hat, target)
        w = q_factor @ rng.standard_normal(q_factor.shape[1]) if config.noisy else 0.0
        x = Ad @ x + Bd @ u + w
        # Kalman filter: predict with the same u, update with the new sample.
        x_hat = Ad @ x_hat + Bd @ u
        P = Ad @ P @ Ad.T + Qd
        z = model.H @ x + (r_factor @ rng.standard_normal(r_factor.shape[1]) if config.noisy else 0.0)
        S = model.H @ P @ model.H.T + Rz
        K = np.linalg.solve(S, model.H @ P).T
        x_hat = x_hat + K @ (z - model.H @ x_hat)
        P = (np.eye(n) - K @ model.H) @ P
        P = 0.5 * (P + P.T)
    times, xs, xhs, targets, safe, ms = (np.array(v) for v in zip(*rows))
    clearance = float(union.signed_distance(xs @ model.C.T).min()) if len(union) else float("inf")
    return FlightTrace(times, xs, xhs, targets, safe.astype(bool), ms, reached, clearance)
