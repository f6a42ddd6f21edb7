"""The wind-augmented quadrotor model (companion.models.wind): Jacobians, gains and the offset it removes."""

from __future__ import annotations

import numpy as np

from companion.lqg import kalman_gain, lqr_gains
from companion.models import quadrotor as quad
from companion.models import wind as W

PARAMS = quad.QuadrotorParams()
WIND = W.WindModel()


def _state(rng: np.random.Generator) -> np.ndarray:
    x = W.hover_state(np.array([4.0, 2.0, 1.2]), 0.4, PARAMS, WIND)
    return x + 0.1 * rng.standard_normal(W.N_STATE)


def _numeric(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = [(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(len(x))]
    return np.array(cols).T


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, u = _state(rng), quad.hover_input(PARAMS) + 0.1 * rng.standard_normal(4)
        A, B = W.dynamics_jacobians(x, u, PARAMS, WIND)
        assert np.allclose(A, _numeric(lambda s: W.dynamics(s, u, PARAMS, WIND), x), atol=1e-6)
        assert np.allclose(B, _numeric(lambda v: W.dynamics(x, v, PARAMS, WIND), u), atol=1e-6)
        H = W.observation_jacobian(x, PARAMS)
        assert np.allclose(H, _numeric(lambda s: W.observe(s, PARAMS), x), atol=1e-6)


def test_still_air_is_the_paper_model():
    x = W.hover_state(np.array([1.0, 2.0, 1.0]), 0.2, PARAMS, WIND)
    x_q, w = x[: quad.N_STATE], x[W.WIND]
    assert not w.any()
    u = quad.hover_input(PARAMS)
    assert np.array_equal(W.dynamics(x, u, PARAMS, WIND)[: quad.N_STATE], quad.dynamics(x_q, u, PARAMS))
    assert np.array_equal(W.observe(x, PARAMS), quad.observe(x_q, PARAMS))


def _linear_model():
    x = W.hover_state(np.array([5.0, 2.0, 1.0]), 0.0, PARAMS, WIND)
    A, B = W.dynamics_jacobians(x, quad.hover_input(PARAMS), PARAMS, WIND)
    C = np.hstack([np.eye(3), np.zeros((3, W.N_STATE - 3))])
    Q_x = np.zeros((W.N_STATE, W.N_STATE))
    Q_x[8, 8] = 1.0
    L, _ = lqr_gains(A, B, C, np.eye(3), np.diag([1.0, 1.0, 1.0, 0.5]), Q_x)
    return x, A, B, L


def test_the_augmented_model_has_gains_and_sees_the_wind():
    x, A, B, L = _linear_model()
    H = W.observation_jacobian(x, PARAMS)
    K, P = kalman_gain(A, H, W.motion_noise(PARAMS, 1.0, WIND), PARAMS.N(1.0))
    wind_std = np.sqrt(np.diag(P)[W.WIND])
    assert np.all(wind_std < 0.2 * WIND.std_mps), wind_std  # the accelerometer and camera reveal it
    assert np.abs(L[:, W.WIND]).max() > 0.05  # the LQR feeds the wind forward


def test_feeding_the_wind_forward_removes_the_steady_offset():
    """A persistent 1 m/s wind, state known: the wind-aware LQR holds within 1 cm where the
    paper's 13-state LQR is blown 10+ cm off its target."""
    _, A, B, L = _linear_model()
    n = quad.N_STATE
    C = np.hstack([np.eye(3), np.zeros((3, n - 3))])
    Q_x = np.diag(np.r_[np.zeros(8), 1.0, np.zeros(4)])
    L_paper, _ = lqr_gains(A[:n, :n], B[:n], C, np.eye(3), np.diag([1.0, 1.0, 1.0, 0.5]), Q_x)

    def offset(gain: np.ndarray) -> float:
        closed = A - B @ gain
        closed[W.WIND, W.WIND] = 0.0  # the true wind persists
        x = np.zeros(W.N_STATE)
        x[W.WIND] = [1.0, 0.0, 0.0]
        for _ in range(20_000):
            x = x + 2e-3 * (closed @ x)
        return float(np.linalg.norm(x[quad.P]))

    assert offset(L) < 0.01
    assert offset(np.hstack([L_paper, np.zeros((4, W.N_WIND))])) > 0.1
