"""The EKF's measurement groups (``companion.estimation.ekf``): the components of z a message
carries, their noise and chi-square gate, the sensors behind them, and each group's recent
innovations (its gated run and mean NIS per component)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.models import wind as air
from companion.models.quadrotor import (
    CAMERA_COMPONENTS,
    IMU_COMPONENTS,
    N_OBS,
    Z_A,
    Z_D,
    Z_ETA,
    Z_G,
    QuadrotorParams,
    R,
    V,
    W,
)
from companion.models.wind import States

Array = NDArray[np.float64]

# The sensors behind z: the camera (b and rho), accelerometer, magnetometer, gyro, altimeter.
_SENSORS = (CAMERA_COMPONENTS, *(np.arange(N_OBS)[s] for s in (Z_A, Z_D, Z_G)), np.array([Z_ETA]))


@dataclass
class Health:
    """A measurement group's recent innovations: its gated run and its mean NIS per component."""

    gated_in_row: int = 0
    nis_mean: float = 1.0  # what a consistent filter gives

    def observe(self, nis_per_component: float, window: int) -> None:
        """Add an update's NIS per component to the mean over about the last ``window`` updates."""
        self.nis_mean += (nis_per_component - self.nis_mean) / window


@dataclass(frozen=True)
class Group:
    """Precomputed per measurement group: indices into z, noise variances, gate threshold."""

    index: NDArray[np.int_]
    noise_var: Array
    noise_cov: Array  # diag(noise_var)
    gate_chi2: float
    name: str  # "camera", "imu" or the component list
    inflated: NDArray[np.int_]  # the states it observes and those driving them (one step of A)
    sensors: tuple[NDArray[np.int_], ...]  # the rows (into index) of each sensor it holds
    sensor_keys: tuple[bytes, ...]  # the key of each one's own group
    # an "imu" group's rows among the IMU's observation (imu_observation), None in its own order
    imu_rows: NDArray[np.int_] | None = None

    @property
    def key(self) -> bytes:
        return self.index.tobytes()


def sensor_rows(index: NDArray[np.int_]) -> tuple[NDArray[np.int_], ...]:
    """The rows of ``index`` that each sensor of z (``_SENSORS``) takes, for the sensors it holds."""
    rows = (np.flatnonzero(np.isin(index, sensor)) for sensor in _SENSORS)
    return tuple(r for r in rows if r.size)


def imu_rows(index: NDArray[np.int_]) -> NDArray[np.int_] | None:
    """Where the components ``index`` of an "imu" group sit among the IMU's rows alone
    (``imu_observation``); None when they are those rows in their order (nothing to pick)."""
    rows = index - IMU_COMPONENTS[0]
    return None if np.array_equal(rows, np.arange(len(IMU_COMPONENTS))) else rows


def group_name(index: NDArray[np.int_]) -> str:
    """ "camera" and "imu" for the groups of the wire's two messages, else the component list."""
    for name, components in (("camera", CAMERA_COMPONENTS), ("imu", IMU_COMPONENTS)):
        if np.array_equal(np.sort(index), components):
            return name
    return f"z{sorted(index.tolist())}"


def driven_states(index: NDArray[np.int_], params: QuadrotorParams, layout: States) -> NDArray[np.int_]:
    """The states the observation components ``index`` depend on, and those whose derivative
    drives them (one step of A), from the Jacobians' structure at a generic state."""
    x, u = (
        _generic_state(params, layout),
        np.array([0.1, -0.1, 0.1, params.hover_thrust_n]),
    )
    seen = np.any(air.observation_jacobian(x, params)[index] != 0.0, axis=0)
    A = air.state_jacobian(x, u, params, layout)
    return np.flatnonzero(seen | np.any(A[seen] != 0.0, axis=0))


def _generic_state(params: QuadrotorParams, layout: States) -> Array:
    """A hover state with every component non-zero, so no Jacobian entry vanishes by accident."""
    x = air.hover_state(np.array([1.0, 2.0, 0.5]), 0.3, params, layout)
    x[V], x[R], x[W] = [0.3, -0.2, 0.1], [0.1, -0.15, 0.3], [0.2, -0.1, 0.1]
    if layout.force is not None:
        x[layout.force], x[layout.scale] = [0.1, -0.2, 0.3], 1.1
    return x
