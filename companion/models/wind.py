"""The quadrotor with the air mass as three more states: the model the companion estimates and
controls with, so that it can fly in wind (and absorb any other steady force the model lacks).

State x = [x_q (13, the paper's state, :mod:`companion.models.quadrotor`), w (3, wind, world
ENU, m/s)]. The quadrotor's drag acts on the airspeed v - w; the accelerometer reads it. The
wind is a first-order Gauss-Markov process (as EKF2 and EKF3 model wind, a slowly varying state):

    w' = -w / tau + n_w,    n_w ~ N(0, (2 sigma^2 / tau) I)

with stationary standard deviation sigma: ``tau`` large makes the wind nearly a random walk
that the accelerometer and the camera reveal; a finite ``tau`` keeps the mode stable, so the
LQR (Eq. 6-7, stabilizability) and the Kalman gain (Eq. 17-18, detectability) of the generic
core exist for the augmented model. The LQR then feeds the estimated wind forward (the
controller leans into it: offset-free to within the model's linearization), and the closed-loop
prediction of the LQG-Obstacle (Eq. 22-24) carries the wind's uncertainty and its gusts, so
gusts and a poorly known wind grow the obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.models import quadrotor as quad

Array = NDArray[np.float64]

N_WIND = 3
N_STATE = quad.N_STATE + N_WIND  # 16
WIND = slice(quad.N_STATE, N_STATE)


@dataclass(frozen=True)
class WindModel:
    """The estimator's and controller's belief about the air mass (not the simulator's wind)."""

    time_constant_s: float = 10.0  # tau: how long a wind persists
    std_mps: float = 1.0  # sigma: the typical wind (prior and stationary standard deviation)

    def __post_init__(self) -> None:
        if not (self.time_constant_s > 0 and self.std_mps > 0):
            raise ValueError(f"wind model needs tau > 0 and sigma > 0, got {self}")

    @property
    def noise_density(self) -> float:
        """The spectral density 2 sigma^2 / tau of n_w ((m/s)^2 / s)."""
        return 2.0 * self.std_mps**2 / self.time_constant_s


def state_dim(wind: WindModel | None) -> int:
    """16 with the wind as a state, 13 for the paper's model alone (``wind`` None)."""
    return quad.N_STATE if wind is None else N_STATE


def split(x: Array) -> tuple[Array, Array | None]:
    """(the quadrotor's 13-D state, the wind (3,), None for a 13-D state) of a state."""
    return x[: quad.N_STATE], (x[WIND] if len(x) > quad.N_STATE else None)


def dynamics(x: Array, u: Array, params: quad.QuadrotorParams, wind: WindModel | None) -> Array:
    """f(x, u) of the augmented state (16,); the paper's f for a 13-D state."""
    x_q, w = split(x)
    if w is None:
        return quad.dynamics(x_q, u, params)
    return np.concatenate([quad.dynamics(x_q, u, params, w), -w / wind.time_constant_s])


def dynamics_jacobians(
    x: Array, u: Array, params: quad.QuadrotorParams, wind: WindModel | None
) -> tuple[Array, Array]:
    """A = df/dx (16x16) and B = df/du (16x4) of the augmented model (Eq. 28 with the wind)."""
    x_q, w = split(x)
    if w is None:
        return quad.dynamics_jacobians(x_q, u, params)
    A_q, B_q = quad.dynamics_jacobians(x_q, u, params, w)
    F_w, _ = quad.wind_jacobians(x_q, params)
    A = np.zeros((N_STATE, N_STATE))
    A[: quad.N_STATE, : quad.N_STATE] = A_q
    A[: quad.N_STATE, WIND] = F_w
    A[WIND, WIND] = -np.eye(N_WIND) / wind.time_constant_s
    return A, np.vstack([B_q, np.zeros((N_WIND, quad.N_INPUT))])


def observe(x: Array, params: quad.QuadrotorParams) -> Array:
    """h(x) (13,): the paper's observations with the accelerometer reading the airspeed's drag."""
    x_q, w = split(x)
    return quad.observe(x_q, params, w)


def observation_jacobian(x: Array, params: quad.QuadrotorParams) -> Array:
    """H = dh/dx (13x16) of the augmented model (Eq. 29 with the wind); 13x13 for a 13-D state."""
    x_q, w = split(x)
    if w is None:
        return quad.observation_jacobian(x_q, params)
    _, H_w = quad.wind_jacobians(x_q, params)
    return np.hstack([quad.observation_jacobian(x_q, params, w), H_w])


def imu_observation(x: Array, params: quad.QuadrotorParams) -> tuple[Array, Array]:
    """h (10,) and H (10 x 16, or 10 x 13 for a 13-D state) of the IMU's components alone
    (:func:`companion.models.quadrotor.imu_observation`, with the wind's columns)."""
    x_q, w = split(x)
    h, H = quad.imu_observation(x_q, params, w)
    if w is None:
        return h, H
    _, H_w = quad.wind_jacobians(x_q, params)
    return h, np.hstack([H, H_w[quad.IMU_COMPONENTS]])


def motion_noise(params: quad.QuadrotorParams, noise_scale: float, wind: WindModel | None) -> Array:
    """M: the quadrotor's motion noise at ``noise_scale`` and, with a wind state, the wind's n_w."""
    if wind is None:
        return params.M(noise_scale)
    M = np.zeros((N_STATE, N_STATE))
    M[: quad.N_STATE, : quad.N_STATE] = params.M(noise_scale)
    # a noise-free plan (noise scale 0, the paper's maximum-likelihood runs) knows the air mass too
    M[WIND, WIND] = (wind.noise_density if noise_scale > 0 else 0.0) * np.eye(N_WIND)
    return M


def hover_state(
    position: Array, yaw_rad: float, params: quad.QuadrotorParams, wind: WindModel | None
) -> Array:
    """The steady state in still air: the paper's hover, and no wind if the wind is a state."""
    x = quad.hover_state(position, yaw_rad, params)
    return x if wind is None else np.concatenate([x, np.zeros(N_WIND)])
