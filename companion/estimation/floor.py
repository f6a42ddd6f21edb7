"""The floor, which the paper's f does not know, in the EKF (:class:`companion.estimation.ekf.EKF`).

The vehicle meets it at p_z = 0: below it with net lift only the downward motion stops; without
lift the vehicle rests, still, level at its heading, those states pinned in P (a resting vehicle
neither slides nor tips). On the floor the floor's reaction is unknown, so the added states (the
wind, the external acceleration, the thrust scale) are not observed while the vehicle rests, nor
in the ``EkfConfig.spool_hold_s`` after the arm while it is still there (an autopilot idles its
motors after the arm whatever it is asked: ArduCopter for 2.6 s); at the arm they go back to their
prior (what the floor taught them before, its reaction taken for a thrust, is not the vehicle's:
thrust scales of 0.04-0.87 at the arm of ArduCopter flights). After that, a vehicle the floor
still holds under a command above its file's hover is heavier than its file, and the floor's
reaction teaches the thrust scale so.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.models.quadrotor import PHI, R, V, W, rotation, yaw_of

Array = NDArray[np.float64]

# p_z, v, roll/pitch, w: the states a vehicle resting on the floor pins.
RESTING_PINNED = np.array([2, 3, 4, 5, 6, 7, 9, 10, 11])


class FloorContact:
    """The EKF's floor: ``_apply_floor`` after each prediction step, ``armed`` at the arm,
    ``_floor_holds`` for ``_observation``. Uses the EKF's x, P, params, config, time_s, states,
    _added, _prior_var and _decouple."""

    _resting = False  # on the floor without lift
    _spool_until_s = -np.inf  # the added states held on the floor until then (armed)

    def armed(self) -> None:
        """The motors armed with the vehicle on the floor (within ``EkfConfig.floor_band_m``): the
        added states back to their prior, held there through the spool-up (module docstring). An
        airborne take-over keeps what the flight has learnt."""
        if not self._added.size or self.x[2] > self.config.floor_band_m:
            return
        self.x[self._added] = 0.0
        if self.states.scale is not None:
            self.x[self.states.scale] = 1.0
        self._decouple(self._added, self._prior_var[self._added])
        self._spool_until_s = self.time_s + self.config.spool_hold_s

    def _floor_holds(self) -> bool:
        """The added states are not observed now (the floor's unknown reaction holds the vehicle)."""
        spooling = self.time_s < self._spool_until_s and self.x[2] <= self.config.floor_band_m
        return (self._resting or spooling) and self._added.size > 0

    def _apply_floor(self) -> None:
        """The floor at p_z = 0, as the vehicle meets it (module docstring)."""
        x = self.x
        self._resting = False
        if x[2] <= 0.0:
            lift_n = rotation(x[R])[2, 2] * x[PHI] - self.params.hover_thrust_n
            x[2] = 0.0
            if lift_n > 0.0:
                x[5] = max(x[5], 0.0)
            else:
                self._resting = True
                x[V], x[W] = 0.0, 0.0
                x[R] = [0.0, 0.0, yaw_of(x[R])]
                self._decouple(RESTING_PINNED, self.config.resting_std**2)
        if self._floor_holds():  # unobserved (_observation): nothing ties them to x
            self._decouple(self._added, np.diag(self.P)[self._added])  # a copy: kept as they are
