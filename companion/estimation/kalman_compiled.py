"""The EKF's Kalman steps compiled by numba: the very functions of
:mod:`companion.estimation.kalman_steps`, with their signatures given, so importing this module
compiles them (once per install: ``python3 tasks.py`` does it at set-up) or loads them from numba's
on-disk cache. :mod:`companion.estimation.kalman` picks this module or those functions."""

from __future__ import annotations

import numba
from numba import types as nt

from companion.estimation import kalman_steps

_f8, _v, _m = nt.float64, nt.float64[::1], nt.float64[:, ::1]  # C-contiguous, as the EKF's are


def _jit(signature, function):
    return numba.njit(signature, cache=True, nogil=True)(function)


propagate = _jit(nt.Tuple((_v, _m))(_v, _m, _v, _m, _f8, _v), kalman_steps.propagate)
gain_terms = _jit(nt.Tuple((_m, _m, _f8))(_m, _m, _m, _v), kalman_steps.gain_terms)
joseph_update = _jit(nt.Tuple((_v, _m))(_v, _m, _m, _m, _m, _v, _v), kalman_steps.joseph_update)
