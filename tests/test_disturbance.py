"""The disturbance (issue 26): an external acceleration and a thrust scale the EKF estimates and the
controller feeds forward, whatever the airframe file says (companion.models.disturbance)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.controller import ControllerConfig
from companion.control.quadrotor_lqg import QuadrotorLqg, QuadrotorLqgConfig, model_view
from companion.estimation.ekf import EKF, EkfConfig
from companion.mavlink.odometry import N_KINEMATIC, OdometryEstimate
from companion.models import quadrotor as quad
from companion.models import wind as air
from companion.models.disturbance import DisturbanceModel
from companion.tools.inprocess import InProcessConfig, InProcessVehicle, mission_physics
from mission.examples import load_example
from sim_vehicle.config import AirframeScales, PhysicsConfig

PARAMS = quad.QuadrotorParams()
BOTH = air.States(air.WindModel(), DisturbanceModel())


def _numeric(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    return np.array([(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(len(x))]).T


@pytest.mark.parametrize("layout", [air.States(None, DisturbanceModel()), BOTH], ids=["alone", "with wind"])
def test_jacobians_match_finite_differences(layout):
    rng = np.random.default_rng(7)
    for _ in range(4):
        x = air.hover_state(np.array([4.0, 2.0, 1.2]), 0.4, PARAMS, layout)
        x = x + 0.1 * rng.standard_normal(layout.n)
        u = quad.hover_input(PARAMS) + 0.1 * rng.standard_normal(4)
        A, B = air.dynamics_jacobians(x, u, PARAMS, layout)
        np.testing.assert_allclose(A, _numeric(lambda s: air.dynamics(s, u, PARAMS, layout), x), atol=1e-6)
        np.testing.assert_allclose(B, _numeric(lambda v: air.dynamics(x, v, PARAMS, layout), u), atol=1e-6)
        H = air.observation_jacobian(x, PARAMS)
        np.testing.assert_allclose(H, _numeric(lambda s: air.observe(s, PARAMS), x), atol=1e-6)
        h, H_imu = air.imu_observation(x, PARAMS)
        np.testing.assert_array_equal(h, air.observe(x, PARAMS)[quad.IMU_COMPONENTS])
        np.testing.assert_allclose(H_imu, H[quad.IMU_COMPONENTS], atol=1e-12)


def test_the_thrust_scale_and_the_force_act_as_the_vehicle_would():
    """theta scales the thrust the vehicle makes of a command; a_ext adds to v' and the accelerometer."""
    x = air.hover_state(np.array([1.0, 1.0, 1.0]), 0.3, PARAMS, BOTH)
    x[BOTH.scale], x[BOTH.force] = 0.8, [0.5, -0.2, 0.0]
    f = air.dynamics(x, quad.hover_input(PARAMS), PARAMS, BOTH)
    assert f[quad.PHI] == pytest.approx(PARAMS.k_phi * (0.8 - 1.0) * PARAMS.hover_thrust_n)
    np.testing.assert_allclose(f[quad.V], [0.5, -0.2, 0.0], atol=1e-12)  # phi is still the hover's
    accel = air.observe(x, PARAMS)[quad.Z_A]
    level = air.observe(air.hover_state(np.array([1.0, 1.0, 1.0]), 0.3, PARAMS, BOTH), PARAMS)[quad.Z_A]
    np.testing.assert_allclose(accel - level, quad.rotation(x[quad.R]).T @ [0.5, -0.2, 0.0], atol=1e-12)


def test_the_model_folds_the_wind_and_the_vertical_force_into_the_sums_the_vehicle_feels():
    view = model_view(PARAMS, BOTH)
    x = air.hover_state(np.zeros(3), 0.0, PARAMS, BOTH)
    x[air.WIND] = [1.0, -2.0, 0.5]
    x[BOTH.force], x[BOTH.scale] = [0.1, 0.2, 0.49], 0.9
    folded = view.T @ x
    drag = PARAMS.k_v / PARAMS.mass_kg
    np.testing.assert_allclose(folded[13:15], [0.1 + drag, 0.2 - 2.0 * drag])
    assert folded[view.scale] == pytest.approx(0.9 + (0.49 + 0.5 * drag) / PARAMS.gravity_mps2)
    assert len(folded) == 16 and view.scale == 15


@pytest.mark.parametrize("theta", [0.77, 1.0, 1.25])
def test_the_thrust_scales_feed_forward_is_exact(theta):
    """At the hover of a vehicle whose thrust is theta times the file's, the setpoint's thrust is the
    file's hover thrust over theta (the LQR's linear feed-forward alone is off by phi-bar dtheta^2)."""
    lqg = QuadrotorLqg(PARAMS, 1.0)
    x_hat = air.hover_state(np.array([2.0, 2.0, 1.0]), 0.0, PARAMS, lqg.config.states)
    x_hat[lqg.config.states.scale] = theta
    x_hat[quad.PHI] = PARAMS.hover_thrust_n  # the vehicle makes the hover thrust
    model, x_bar = lqg.model_for(x_hat)
    u = lqg.control(model, lqg.deviation(x_hat, x_bar), x_hat[quad.P])
    assert theta * u[3] == pytest.approx(PARAMS.hover_thrust_n, rel=2e-3)
    np.testing.assert_allclose(u[:3], 0.0, atol=1e-9)


@pytest.mark.parametrize("push_mps2", [0.0, 0.6])
def test_a_disturbance_observer_on_the_autopilots_estimate(push_mps2):
    """Flying on the autopilot's estimate (ODOMETRY, 30 Hz), the velocity it reports corrects the
    force, P a covariance throughout: a vehicle at hover thrust drifting east under an unmodelled
    push a (v' = a - (k_v / m) v, the file's drag) leaves the EKF's force at the push within 0.1
    m/s^2 after 5 s, and at zero without one."""
    config = EkfConfig(disturbance=DisturbanceModel())
    x = air.hover_state(np.array([2.0, 2.0, 1.0]), 0.0, PARAMS, air.States(None, config.disturbance))
    ekf = EKF(x, config.prior_cov(), 0.0, PARAMS, 1.0, config)
    cov, kinematic, c = 1e-4 * np.eye(N_KINEMATIC), x[:N_KINEMATIC].copy(), PARAMS.k_v / PARAMS.mass_kg
    for k in range(1, 151):
        t = k / 30.0
        kinematic[quad.P] = [2.0 + push_mps2 / c * (t - (1.0 - math.exp(-c * t)) / c), 2.0, 1.0]
        kinematic[quad.V] = [push_mps2 / c * (1.0 - math.exp(-c * t)), 0.0, 0.0]
        ekf.adopt(OdometryEstimate(round(t * 1e6), kinematic.copy(), cov), quad.hover_input(PARAMS))
        # a covariance still: the update of the added states alone left P indefinite within five
        # estimates (the thrust scale's variance negative), and the observer ran away in flight
        assert np.linalg.eigvalsh(ekf.P)[0] > -1e-9, (k, np.diag(ekf.P))
    d = ekf.disturbance()
    assert d.force_mps2[0] == pytest.approx(push_mps2, abs=0.1) and abs(d.force_mps2[1]) < 0.1
    assert d.thrust_scale == pytest.approx(1.0, abs=0.05)


def _fly(backend, scales, lqg=QuadrotorLqgConfig()):
    """3-Window in process (30 s at most) on ``backend``, the vehicle ``scales`` off the file."""
    mission = load_example("3-window")
    physics = mission_physics(mission, PhysicsConfig(backend=backend, airframe_scales=scales))
    flight = InProcessVehicle(mission, physics, ControllerConfig(lqg=lqg))
    while not flight.done(InProcessConfig(max_time_s=30.0)):
        flight.cycle()
    return flight


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["paper", "rotorpy"])
def test_a_heavier_vehicle_than_its_file_flies_to_the_goal_and_is_told(backend):
    """30 % heavier than the file (a payload): the goal, no contact, the thrust scale within 3 % of
    1 / 1.3, and a model_mismatch event naming it; without the disturbance the paper airframe on its
    own backend sags and never gets there."""
    flight = _fly(backend, AirframeScales(mass_scale=1.3))
    result = flight.result([])
    assert result.goal_reached and result.collisions == 0, result
    assert flight.core.ekf.disturbance().thrust_scale == pytest.approx(1 / 1.3, rel=0.03)
    (event,) = [e for e in flight.events if e.name == "model_mismatch"]
    assert any("thrust scale" in reason for reason in event.fields["reasons"])
    # told as soon as it is significant (at take-off): the truth within two of its reported sigmas
    assert abs(event.fields["thrust_scale"] - 1 / 1.3) < 2.0 * event.fields["thrust_scale_std"], event.fields
    assert event.fields["mass_kg"] == pytest.approx(0.5 / event.fields["thrust_scale"], rel=1e-3)
    if backend == "paper":
        before = _fly(backend, AirframeScales(mass_scale=1.3), lqg=QuadrotorLqgConfig(disturbance=None))
        assert not before.result([]).goal_reached
