"""The EKF's Kalman steps compiled by numba give the numpy functions' numbers bit for bit
(companion/estimation/kalman.py), so a board with LQGO_NUMBA=0 flies the same flights."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation import kalman, kalman_steps

STATE_SIZES = (13, 16, 17, 20)  # the paper's, with the wind, the disturbance, both


def _case(rng: np.random.Generator, n: int, rows: int) -> dict[str, np.ndarray]:
    L = rng.standard_normal((n, n))
    return {
        "x": rng.standard_normal(n),
        "P": L @ L.T,
        "A": rng.standard_normal((n, n)),
        "xdot": rng.standard_normal(n),
        "q": rng.random(n),
        "H": rng.standard_normal((rows, n)),
        "e": rng.standard_normal(rows),
        "noise_var": rng.random(rows) + 0.1,
    }


@pytest.mark.skipif(not kalman.COMPILED, reason="numba does not import here (or LQGO_NUMBA=0)")
@pytest.mark.parametrize("n", STATE_SIZES)
def test_the_compiled_steps_are_the_numpy_steps_bit_for_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for rows in (1, 3, 10, 13):  # one sensor, the camera, the IMU, every component
        c = _case(rng, n, rows)
        compiled = kalman.propagate(c["x"], c["P"], c["xdot"], c["A"], 1 / 60, c["q"])
        plain = kalman_steps.propagate(c["x"], c["P"], c["xdot"], c["A"], 1 / 60, c["q"])
        for a, b in zip(compiled, plain):
            np.testing.assert_array_equal(a, b)
        R = np.diag(c["noise_var"])
        compiled_terms = kalman.gain_terms(c["P"], c["H"], R, c["e"])
        plain_terms = kalman_steps.gain_terms(c["P"], c["H"], R, c["e"])
        for a, b in zip(compiled_terms, plain_terms):
            np.testing.assert_array_equal(a, b)
        args = (c["x"], c["P"], c["H"], *plain_terms[:2], c["noise_var"], c["e"])
        for a, b in zip(kalman.joseph_update(*args), kalman_steps.joseph_update(*args)):
            np.testing.assert_array_equal(a, b)


def test_numpys_inverse_is_the_solve_against_the_identity_the_steps_use() -> None:
    """S^-1 as numpy's inv computes it (the EKF's before the steps were compiled): the flights
    did not move."""
    rng = np.random.default_rng(3)
    for m in range(1, 14):
        L = rng.standard_normal((m, m))
        S = L @ L.T + np.eye(m)
        np.testing.assert_array_equal(
            np.linalg.inv(S), kalman_steps.gain_terms(S, np.eye(m), 0 * S, np.ones(m))[1]
        )


def test_a_singular_innovation_covariance_raises_lin_alg_error() -> None:
    with pytest.raises(np.linalg.LinAlgError):
        kalman.gain_terms(np.zeros((3, 3)), np.eye(3), np.zeros((3, 3)), np.ones(3))
