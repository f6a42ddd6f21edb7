"""The EKF's Kalman steps (:mod:`companion.estimation.kalman_steps`): compiled by numba where it
imports (:mod:`companion.estimation.kalman_compiled`), else those functions as they are.
``LQGO_NUMBA=0`` chooses the numpy ones (:mod:`companion.compiled`); both give the same numbers bit
for bit (tests/test_kalman_steps.py)."""

from __future__ import annotations

from companion.compiled import kernels

_kernels, COMPILED = kernels("companion.estimation.kalman_compiled", "companion.estimation.kalman_steps")
propagate = _kernels.propagate
gain_terms = _kernels.gain_terms
joseph_update = _kernels.joseph_update

__all__ = ["COMPILED", "gain_terms", "joseph_update", "propagate"]
