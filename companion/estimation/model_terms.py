"""The model terms the EKF evaluates every step: f and A for a prediction step, the IMU's h and H
for an update. Compiled (:mod:`companion.models.model_compiled`, the same numbers bit for bit)
where numba imports and the file has drag (k_v > 0: a_ext folded into an effective wind, as the
numpy functions do), else the numpy model functions themselves (``companion.models.wind``).
``LQGO_NUMBA=0`` chooses numpy (:mod:`companion.compiled`)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.compiled import compiled_module
from companion.models import wind as air
from companion.models.quadrotor import QuadrotorParams
from companion.models.wind import States

Array = NDArray[np.float64]


_KERNELS = compiled_module("companion.models.model_compiled")  # None: the numpy functions
COMPILED = _KERNELS is not None


def packed(params: QuadrotorParams) -> Array:
    """The parameters the kernels read: (mass, gravity, k_v, k_w, k_phi, k_d east, north, up)."""
    head = (params.mass_kg, params.gravity_mps2, params.k_v, params.k_w, params.k_phi)
    return np.array([*head, *params.k_d_gauss], dtype=float)


@lru_cache(maxsize=16)
def layout_vector(layout: States) -> Array:
    """(wind, force, scale time constants) of ``layout``, 0 for a state it does not have."""
    wind, disturbance = layout.wind, layout.disturbance
    taus = (
        0.0 if wind is None else wind.time_constant_s,
        0.0 if disturbance is None else disturbance.force_time_constant_s,
        0.0 if disturbance is None else disturbance.scale_time_constant_s,
    )
    return np.array(taus, dtype=float)


class ModelTerms:
    """f, A and the IMU's h, H of ``params``'s vehicle, compiled when it can be."""

    def __init__(self, params: QuadrotorParams) -> None:
        self.params = params
        self.compiled = COMPILED and params.k_v > 0.0
        self._packed = packed(params)
        self._layouts: dict[int, tuple[States, Array]] = {}  # by id: hashing a layout costs microseconds

    def _layout(self, layout: States) -> Array:
        entry = self._layouts.get(id(layout))
        if entry is None or entry[0] is not layout:
            entry = self._layouts[id(layout)] = (layout, layout_vector(layout))
        return entry[1]

    def predict(self, x: Array, u: Array, layout: States) -> tuple[Array, Array]:
        """(f(x, u), A = df/dx) of the augmented model ``layout`` (wind.dynamics, wind.state_jacobian)."""
        if self.compiled:
            return _KERNELS.predict_terms(x, np.ascontiguousarray(u), self._packed, self._layout(layout))
        return air.dynamics(x, u, self.params, layout), air.state_jacobian(x, u, self.params, layout)

    def imu(self, x: Array) -> tuple[Array, Array]:
        """h (10,) and H (10 x n) of the IMU's components (wind.imu_observation)."""
        if self.compiled:
            return _KERNELS.imu_terms(x, self._packed, self._layout(air.layout_of(x)))
        return air.imu_observation(x, self.params)
