"""The controller's model of a tilted vehicle (issue 26): a vehicle leaning into a force its file
does not know (drag several times the file's, wind) is tilted 30-50 degrees, far from the level
hover the model is linearized about (companion.control.quadrotor_lqg, QuadrotorLqg.deviation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from companion.control.quadrotor_lqg import QuadrotorLqg
from companion.models import quadrotor as quad
from companion.models import wind as air

PARAMS = quad.QuadrotorParams()
G = PARAMS.gravity_mps2


def _leaning(lqg: QuadrotorLqg, yaw_rad: float, tilt_rad: float, azimuth_rad: float) -> np.ndarray:
    """An estimate at rest, tilted ``tilt_rad`` towards ``azimuth_rad`` (world ENU) at heading
    ``yaw_rad``, its lift the weight's (phi cos(tilt) = m g) and the external force cancelling the
    thrust's horizontal part: a vehicle holding still against a force, its acceleration zero."""
    layout = lqg.config.states
    x_hat = air.hover_state(np.array([3.0, 2.0, 1.0]), yaw_rad, PARAMS, layout)
    axis = np.array([-math.sin(azimuth_rad), math.cos(azimuth_rad), 0.0])  # tilts e3 towards the azimuth
    attitude = Rotation.from_rotvec(tilt_rad * axis) * Rotation.from_euler("z", yaw_rad)
    x_hat[quad.R] = attitude.as_rotvec()
    b = attitude.as_matrix()[:, 2]
    x_hat[quad.PHI] = PARAMS.hover_thrust_n / b[2]
    x_hat[layout.force] = [-G * b[0] / b[2], -G * b[1] / b[2], 0.0]
    return x_hat


@pytest.mark.parametrize("yaw_deg", [0.0, 100.0, 179.0, -135.0])
@pytest.mark.parametrize("tilt_deg", [10.0, 35.0, 50.0])
def test_a_vehicle_leaning_still_into_a_force_is_still_to_the_model(yaw_deg, tilt_deg):
    """The linear model's acceleration at the deviation of a vehicle that leans still into a force
    is the vehicle's (zero): its thrust is the weight's over cos(tilt), not above the hover's, and
    its thrust's horizontal part is g tan(tilt), not g tilt. Linearized about the level hover
    without the tilt taken into the deviation, the model saw it climb at g (1 / cos(tilt) - 1),
    2.2 m/s^2 at 35 degrees, and the controller cut the thrust: the vehicle sank."""
    lqg = QuadrotorLqg(PARAMS, 1.0)
    x_hat = _leaning(lqg, math.radians(yaw_deg), math.radians(tilt_deg), 0.7)
    truth = air.dynamics(x_hat, quad.hover_input(PARAMS), PARAMS, lqg.config.states)[quad.V]
    np.testing.assert_allclose(truth, 0.0, atol=1e-9)
    model, x_bar = lqg.model_for(x_hat)
    linear = (model.A @ lqg.deviation(x_hat, x_bar))[quad.V]
    np.testing.assert_allclose(linear, truth, atol=0.02 * G * math.tan(math.radians(tilt_deg)))


@pytest.mark.parametrize("tilt_deg", [20.0, 35.0, 50.0])
def test_the_setpoint_keeps_a_leaning_vehicles_lift(tilt_deg):
    """Holding its position, the vehicle is sent the thrust whose vertical part is its weight."""
    lqg = QuadrotorLqg(PARAMS, 1.0)
    x_hat = _leaning(lqg, 0.4, math.radians(tilt_deg), -2.0)
    model, x_bar = lqg.model_for(x_hat)
    u = lqg.control(model, lqg.deviation(x_hat, x_bar), x_hat[quad.P])
    lift = u[3] * quad.rotation(x_hat[quad.R])[2, 2]
    assert lift == pytest.approx(PARAMS.hover_thrust_n, rel=0.03)


def test_the_level_hover_is_unchanged():
    """At a level hover the deviation is the plain difference (the tilt takes nothing away)."""
    lqg = QuadrotorLqg(PARAMS, 1.0)
    x_hat = air.hover_state(np.array([1.0, 2.0, 1.0]), 2.5, PARAMS, lqg.config.states)
    x_bar, _ = lqg.steady_state(x_hat)
    np.testing.assert_allclose(lqg.deviation(x_hat, x_bar), lqg.view.T @ x_hat - x_bar, atol=1e-12)


def test_the_input_limits_thrust_is_the_vehicles_at_the_tilt():
    """The thrust sent is u-bar + (u - u-bar) / theta, theta with the tilt's loss of lift, so the
    model's thrust limits about u-bar are theta times the vehicle's (cos(tilt) of them here)."""
    lqg = QuadrotorLqg(PARAMS, 1.0)
    x_hat = _leaning(lqg, 0.0, math.radians(40.0), 1.0)
    level = lqg.input_limits()
    leaning = lqg.input_limits(lqg.deviation(x_hat, lqg.steady_state(x_hat)[0]))
    c = math.cos(math.radians(40.0))
    np.testing.assert_allclose([leaning.lo[3], leaning.hi[3]], [c * level.lo[3], c * level.hi[3]], rtol=1e-9)
    np.testing.assert_array_equal(leaning.lo[:3], level.lo[:3])
