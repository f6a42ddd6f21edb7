"""The vehicle's own estimate: what an autopilot's filter (PX4's EKF2 with motion capture or GPS)
would hold, for the autopilot's own modes (HOLD, TAKEOFF, LAND) to fly on.

The simulator knows the truth; the estimate is the truth plus an error that is a first-order
Gauss-Markov process per axis, for the position and for the velocity:

    e' = -e / tau + n,    stationary standard deviation sigma,

sampled exactly at each frame (e <- a e + sqrt(1 - a^2) sigma w, a = exp(-dt / tau), w ~ N(0, I)),
from its stationary law at boot, scaled by the simulator's noise scale (``SIM_NOISE_SCALE``; 0: the
estimate is the truth). So its error follows the covariance it reports (diag sigma^2),
which is the estimator's honesty. ``bias_enu_m`` adds a constant position error the reported
covariance does not show: an estimator that lies by a stated amount. Attitude and body rates are
taken as true (an autopilot's attitude estimate is far better than its position's). The vehicle
publishes it as ODOMETRY (``reported``), for a companion flying on the autopilot's estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.mavlink import odometry
from companion.mavlink.odometry import OdometryEstimate
from companion.models import quadrotor as quad

Array = np.ndarray


@dataclass(frozen=True)
class EstimatorConfig:
    """The on-board estimate's error model (world ENU; SI)."""

    position_std_m: float = 0.02  # per axis, stationary
    velocity_std_mps: float = 0.03  # per axis, stationary
    time_constant_s: float = 2.0  # tau: how long an error persists
    bias_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # unreported position error

    def __post_init__(self) -> None:
        if not (self.position_std_m >= 0 and self.velocity_std_mps >= 0 and self.time_constant_s > 0):
            raise ValueError(f"estimator error model needs sigma >= 0 and tau > 0, got {self}")
        if not all(math.isfinite(b) for b in self.bias_enu_m):
            raise ValueError(f"estimator bias must be finite, got {self.bias_enu_m}")


class OnboardEstimator:
    """Truth plus the error of :class:`EstimatorConfig`, stepped once per frame (seeded ``rng``)."""

    def __init__(self, config: EstimatorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._sigma = np.r_[np.full(3, config.position_std_m), np.full(3, config.velocity_std_mps)]
        self._error = self._sigma * rng.standard_normal(6)  # from the stationary law
        self.estimate: Array | None = None  # the newest (13,), after the first step
        self.noise_scale = 1.0  # of the newest step

    def step(self, x_true: Array, dt_s: float, noise_scale: float = 1.0) -> Array:
        """The estimate of ``x_true`` (the paper's 13-state), ``dt_s`` after the last one, its random
        error scaled by ``noise_scale`` (the simulator's: 0, a noise-free run, has none; the bias
        stays)."""
        a = math.exp(-dt_s / self.config.time_constant_s)
        self._error = a * self._error + math.sqrt(1.0 - a * a) * self._sigma * self._rng.standard_normal(6)
        x = np.array(x_true, dtype=float)
        x[quad.P] += noise_scale * self._error[:3] + np.asarray(self.config.bias_enu_m)
        x[quad.V] += noise_scale * self._error[3:]
        self.noise_scale = noise_scale
        self.estimate = x
        return x

    @property
    def position_cov(self) -> Array:
        """The covariance the estimator reports for its position (3x3, m^2): the bias not in it."""
        return np.diag((self.noise_scale * self._sigma[:3]) ** 2)

    @property
    def velocity_cov(self) -> Array:
        """The reported velocity covariance (3x3, (m/s)^2)."""
        return np.diag((self.noise_scale * self._sigma[3:]) ** 2)

    def reported(self, time_usec: int) -> OdometryEstimate:
        """The newest estimate as ODOMETRY reports it: the twelve kinematic states and the
        covariance the estimator claims (position and velocity; attitude and rates are exact here)."""
        assert self.estimate is not None, "step() first"
        P = np.zeros((odometry.N_KINEMATIC, odometry.N_KINEMATIC))
        P[quad.P, quad.P], P[quad.V, quad.V] = self.position_cov, self.velocity_cov
        return OdometryEstimate(time_usec, self.estimate[: odometry.N_KINEMATIC].copy(), P)
