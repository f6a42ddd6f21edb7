"""The paper's quadrotor model: hover equilibrium and analytic Jacobians against finite differences."""

import numpy as np
import pytest

from companion.models import quadrotor as q

PRM = q.QuadrotorParams()


def _central_difference(fun, x, eps=1e-6):
    cols = [(fun(x + eps * e) - fun(x - eps * e)) / (2 * eps) for e in np.eye(x.size)]
    return np.array(cols).T


@pytest.mark.parametrize("seed", range(5))
def test_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=q.N_STATE)
    x[2], x[q.PHI] = 1.0, 5.0
    u = rng.normal(size=q.N_INPUT)
    A, B = q.dynamics_jacobians(x, u, PRM)
    np.testing.assert_allclose(A, _central_difference(lambda s: q.dynamics(s, u, PRM), x), atol=1e-6)
    np.testing.assert_allclose(B, _central_difference(lambda s: q.dynamics(x, s, PRM), u), atol=1e-6)
    H = q.observation_jacobian(x, PRM)
    np.testing.assert_allclose(H, _central_difference(lambda s: q.observe(s, PRM), x), atol=1e-6)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_hover_is_a_steady_state(yaw):
    x = q.hover_state(np.array([1.0, 2.0, 1.5]), yaw, PRM)
    np.testing.assert_allclose(q.dynamics(x, q.hover_input(PRM), PRM), 0.0, atol=1e-12)
    assert q.yaw_of(x[q.R]) == pytest.approx(yaw)


def test_axis_angle_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        r = rng.normal(size=3)
        r *= rng.uniform(0, 3.0) / np.linalg.norm(r)
        np.testing.assert_allclose(q.axis_angle(q.rotation(r)), r, atol=1e-9)


# --- wind: drag on the airspeed v - wind --------------------------------------------------------


def _random_point(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=q.N_STATE)
    x[2], x[q.PHI] = 1.0, 5.0
    return x, rng.normal(size=q.N_INPUT), rng.normal(size=3)


@pytest.mark.parametrize("seed", range(5))
def test_no_wind_is_still_air_bit_for_bit(seed):
    x, u, _ = _random_point(seed)
    np.testing.assert_array_equal(q.dynamics(x, u, PRM, np.zeros(3)), q.dynamics(x, u, PRM))
    np.testing.assert_array_equal(q.observe(x, PRM, np.zeros(3)), q.observe(x, PRM))
    np.testing.assert_array_equal(q.observation_jacobian(x, PRM, np.zeros(3)), q.observation_jacobian(x, PRM))


@pytest.mark.parametrize("seed", range(5))
def test_wind_is_drag_on_the_airspeed(seed):
    """Wind w is the same as flying at v - w in still air, for the drag and the accelerometer only."""
    x, u, wind = _random_point(seed)
    air = x.copy()
    air[q.V] -= wind
    f, f_air = q.dynamics(x, u, PRM, wind), q.dynamics(air, u, PRM)
    np.testing.assert_array_equal(f[q.P], x[q.V])  # p' is the ground velocity
    np.testing.assert_allclose(f[3:], f_air[3:], atol=1e-12)
    np.testing.assert_allclose(q.observe(x, PRM, wind)[q.Z_A], q.observe(air, PRM)[q.Z_A], atol=1e-12)
    np.testing.assert_array_equal(
        np.delete(q.observe(x, PRM, wind), [3, 4, 5]), np.delete(q.observe(x, PRM), [3, 4, 5])
    )


@pytest.mark.parametrize("seed", range(5))
def test_jacobians_in_wind_match_finite_differences(seed):
    x, u, wind = _random_point(seed)
    A, B = q.dynamics_jacobians(x, u, PRM, wind)
    np.testing.assert_allclose(A, _central_difference(lambda s: q.dynamics(s, u, PRM, wind), x), atol=1e-6)
    np.testing.assert_allclose(B, _central_difference(lambda s: q.dynamics(x, s, PRM, wind), u), atol=1e-6)
    np.testing.assert_array_equal(A, q.dynamics_jacobians(x, u, PRM)[0])  # the wind changes neither A
    H = q.observation_jacobian(x, PRM, wind)
    np.testing.assert_allclose(H, _central_difference(lambda s: q.observe(s, PRM, wind), x), atol=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_wind_jacobians_match_finite_differences(seed):
    x, u, wind = _random_point(seed)
    F_w, H_w = q.wind_jacobians(x, PRM)
    assert F_w.shape == (q.N_STATE, 3) and H_w.shape == (q.N_OBS, 3)
    np.testing.assert_allclose(F_w, _central_difference(lambda w: q.dynamics(x, u, PRM, w), wind), atol=1e-6)
    np.testing.assert_allclose(H_w, _central_difference(lambda w: q.observe(x, PRM, w), wind), atol=1e-6)
    A, _ = q.dynamics_jacobians(x, u, PRM)
    np.testing.assert_allclose(F_w[q.V], -A[q.V, q.V], atol=1e-15)
    np.testing.assert_allclose(H_w[q.Z_A], -q.observation_jacobian(x, PRM)[q.Z_A, q.V], atol=1e-15)


def test_the_camera_and_imu_rows_alone_are_the_full_models_rows():
    """camera_observation and imu_observation (the EKF's two updates) are h and H's camera and
    IMU rows, bit for bit, for the paper's 13 states and the wind-augmented 16, the airspeed's
    drag included."""
    from companion.models import wind as air

    params = q.QuadrotorParams()
    rng = np.random.default_rng(4)
    for _ in range(5):
        x = q.hover_state(np.array([3.0, 2.0, 1.2]) + 0.5 * rng.standard_normal(3), 0.3, params)
        x[q.R] += 0.2 * rng.standard_normal(3)
        for state in (x, np.concatenate([x, [0.5, -0.2, 0.1]])):
            h, H = q.camera_observation(state, params)
            np.testing.assert_array_equal(h, air.observe(state, params)[q.CAMERA_COMPONENTS])
            np.testing.assert_array_equal(H, air.observation_jacobian(state, params)[q.CAMERA_COMPONENTS])
            state[q.V] = rng.standard_normal(3)  # moving: the accelerometer reads drag
            h, H = air.imu_observation(state, params)
            np.testing.assert_array_equal(h, air.observe(state, params)[q.IMU_COMPONENTS])
            np.testing.assert_array_equal(H, air.observation_jacobian(state, params)[q.IMU_COMPONENTS])
