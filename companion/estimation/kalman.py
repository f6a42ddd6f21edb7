"""The EKF's Kalman steps (:mod:`companion.estimation.kalman_steps`), compiled by numba where it
imports (signatures given: compiled at import, once per install, ``python3 tasks.py`` does it at
set-up, then loaded from numba's on-disk cache), else those functions as they are. ``LQGO_NUMBA=0``
chooses the numpy ones (:mod:`companion.compiled`); both give the same numbers bit for bit
(tests/test_kalman_steps.py)."""

from __future__ import annotations

from companion.compiled import compiled_wanted
from companion.estimation import kalman_steps


def _compiled() -> tuple:
    import numba
    from numba import types as nt

    f8, v, m = nt.float64, nt.float64[::1], nt.float64[:, ::1]  # C-contiguous, as the EKF's are

    def jit(signature, function):
        return numba.njit(signature, cache=True, nogil=True)(function)

    return (
        jit(nt.Tuple((v, m))(v, m, v, m, f8, v), kalman_steps.propagate),
        jit(nt.Tuple((m, m, f8))(m, m, m, v), kalman_steps.gain_terms),
        jit(nt.Tuple((v, m))(v, m, m, m, m, v, v), kalman_steps.joseph_update),
    )


COMPILED = False
propagate, gain_terms, joseph_update = (
    kalman_steps.propagate,
    kalman_steps.gain_terms,
    kalman_steps.joseph_update,
)
if compiled_wanted():
    try:
        propagate, gain_terms, joseph_update = _compiled()
        COMPILED = True
    except ImportError:  # no numba, or one built for another numpy: the numpy steps
        pass

__all__ = ["COMPILED", "gain_terms", "joseph_update", "propagate"]
