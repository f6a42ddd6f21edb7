"""Any start heading (issue 26): the exact attitude kinematics r' = J_r(r)^-1 w, the controller's
deviation taken in its linearization's branch of the axis-angle, the simulator's attitude kept in
the ball, ``--yaw``, and flights from headings around the circle on both physics backends."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from companion.cli import build_parser
from companion.control.quadrotor_lqg import QuadrotorLqg, QuadrotorLqgConfig
from companion.models import quadrotor as q
from sim_vehicle.config import PhysicsConfig, WindConfig
from sim_vehicle.physics import QuadrotorSim

PRM = q.QuadrotorParams()


def _central_difference(fun, x, eps=1e-6):
    return np.array([(fun(x + eps * e) - fun(x - eps * e)) / (2 * eps) for e in np.eye(x.size)]).T


def _attitude(yaw_deg, roll=0.0, pitch=0.0):
    """The axis-angle (|r| <= pi) of heading ``yaw_deg`` about world z, then roll and pitch in the body."""
    rot = Rotation.from_euler("z", yaw_deg, degrees=True) * Rotation.from_euler("xy", [roll, pitch])
    return q.axis_angle(rot.as_matrix())


def _angle_between(Ra, Rb):
    return float(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec()))


def _integrate_attitude(r, w, seconds, kinematics, dt=1.0 / 240.0):
    """r after ``seconds`` of constant body rates w: RK4 of r' = kinematics(r, w), kept in the ball."""
    for _ in range(round(seconds / dt)):
        k1 = kinematics(r, w)
        k2 = kinematics(r + 0.5 * dt * k1, w)
        k3 = kinematics(r + 0.5 * dt * k2, w)
        k4 = kinematics(r + dt * k3, w)
        r = q.wrap_axis_angle(r + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))[0]
    return r


def _model_kinematics(r, w):
    """r' of the model's own f (the attitude rows of q.dynamics, the rates held by u = w)."""
    x = q.hover_state(np.zeros(3), 0.0, PRM)
    x[q.R], x[q.W] = r, w
    return q.dynamics(x, np.array([*w, PRM.hover_thrust_n]), PRM)[q.R]


# ----- the kinematics against a rigid body ---------------------------------------------------------
@pytest.mark.parametrize("yaw_deg", [180.0, 179.0, -179.0, 178.0, 90.0, 0.0])
@pytest.mark.parametrize("w", [(1.0, 0.0, 0.0), (0.0, -1.2, 0.0), (0.8, -0.5, 1.5)])
def test_the_kinematics_turn_the_body_as_a_rigid_body_does(yaw_deg, w):
    """From headings at and next to pi, with body rates that take |r| across pi: the model's r'
    integrated gives the rigid body's attitude R0 exp(t [w]) (scipy's Rotation) to RK4's accuracy."""
    w = np.array(w)
    r0 = _attitude(yaw_deg, 0.05, -0.03)
    r = _integrate_attitude(r0, w, 1.5, _model_kinematics)
    truth = Rotation.from_rotvec(r0) * Rotation.from_rotvec(1.5 * w)
    assert np.linalg.norm(r) <= math.pi
    assert _angle_between(q.rotation(r), truth.as_matrix()) < 1e-8


def test_the_papers_small_angle_kinematics_are_wrong_facing_backwards():
    """Why the model's kinematics are exact: the paper's r' = w + [r] w / 2 turns a roll-rate
    command at a heading of 180 degrees 32.5 degrees off-axis and 18.5 % too fast."""
    r = np.array([0.0, 0.0, math.pi])
    w = np.array([1.0, 0.0, 0.0])
    implied = q.right_jacobian(r) @ (w + 0.5 * np.cross(r, w))  # the body rate that r' stands for
    assert np.linalg.norm(implied) == pytest.approx(1.185, abs=1e-3)
    assert math.degrees(math.atan2(abs(implied[1]), implied[0])) == pytest.approx(32.5, abs=0.1)
    np.testing.assert_allclose(q.right_jacobian(r) @ _model_kinematics(r, w), w, atol=1e-15)
    paper = _integrate_attitude(r, w, 0.5, lambda r, w: w + 0.5 * np.cross(r, w))
    truth = Rotation.from_rotvec(r) * Rotation.from_rotvec(0.5 * w)
    assert _angle_between(q.rotation(paper), truth.as_matrix()) > 0.02  # 1.5 degrees in half a radian


def test_the_inverse_right_jacobian_inverts_the_right_jacobian_over_the_ball():
    rng = np.random.default_rng(26)
    radii = [0.0, 1e-9, 1e-4, 0.1, 0.4999, 0.5, 0.5001, 1.0, 2.0, 3.0, math.pi - 1e-9, math.pi, 3.3]
    for theta in radii + list(rng.uniform(0.0, math.pi, 30)):
        axis = rng.normal(size=3)
        r = theta * axis / np.linalg.norm(axis)
        np.testing.assert_allclose(q.inverse_right_jacobian(r) @ q.right_jacobian(r), np.eye(3), atol=1e-12)


def test_the_kinematics_coefficients_are_smooth_across_the_series_switch():
    """c and d from their series below theta = 0.5 and their closed forms above agree at the switch."""
    below, above = q._kinematics_coefficients(0.25 * (1 - 1e-12)), q._kinematics_coefficients(0.25)
    np.testing.assert_allclose(below, above, rtol=1e-12)
    c0, d0 = q._kinematics_coefficients(0.0)
    assert (c0, d0) == (pytest.approx(1 / 12, rel=1e-15), pytest.approx(1 / 360, rel=1e-15))
    c_pi, _ = q._kinematics_coefficients(math.pi**2)
    assert c_pi == pytest.approx(1 / math.pi**2, rel=1e-15)  # cot(pi / 2) = 0: regular at pi


@pytest.mark.parametrize("theta", [0.0, 1e-6, 0.3, 0.4999, 0.5001, 1.7, 3.0, math.pi - 1e-6, math.pi, 3.4])
def test_the_kinematics_jacobian_matches_finite_differences(theta):
    rng = np.random.default_rng(int(theta * 1000))
    axis = rng.normal(size=3)
    r, w = theta * axis / np.linalg.norm(axis), rng.normal(size=3)
    np.testing.assert_allclose(
        q.attitude_rate_jacobian(r, w),
        _central_difference(lambda s: q.inverse_right_jacobian(s) @ w, r),
        atol=2e-9,
    )


@pytest.mark.parametrize("yaw_deg", [180.0, 179.0, -179.0, 90.0])
def test_the_models_jacobians_match_finite_differences_facing_any_way(yaw_deg):
    x = q.hover_state(np.array([1.0, 2.0, 1.5]), math.radians(yaw_deg), PRM)
    x[q.R] = _attitude(yaw_deg, 0.1, -0.2)
    x[q.V], x[q.W] = [0.5, -0.3, 0.2], [0.4, -0.7, 0.9]
    u = np.array([0.1, 0.2, -0.3, 5.0])
    A, B = q.dynamics_jacobians(x, u, PRM)
    np.testing.assert_allclose(A, _central_difference(lambda s: q.dynamics(s, u, PRM), x), atol=1e-6)
    np.testing.assert_allclose(B, _central_difference(lambda s: q.dynamics(x, s, PRM), u), atol=1e-6)


@pytest.mark.parametrize("yaw", [math.pi, -math.pi, 3.0])
def test_hover_is_a_steady_state_facing_backwards(yaw):
    x = q.hover_state(np.array([1.0, 2.0, 1.5]), yaw, PRM)
    np.testing.assert_allclose(q.dynamics(x, q.hover_input(PRM), PRM), 0.0, atol=1e-12)


# ----- the controller's deviation: in the branch of its linearization ------------------------------
def _other_branch(r):
    """The other axis-angle vector of the same rotation: (|r| - 2 pi) r_hat."""
    theta = np.linalg.norm(r)
    return (1.0 - 2.0 * math.pi / theta) * r


@pytest.mark.parametrize("yaw_deg", [180.0, 179.9, 179.0, -179.0, -179.9, 177.6])
@pytest.mark.parametrize("tilt", [(0.08, 0.0), (0.0, -0.08), (0.05, 0.06)])
def test_the_deviation_takes_the_attitude_in_the_bins_branch(yaw_deg, tilt):
    """Near a heading of pi, x-hat's attitude and its other axis-angle vector give the same deviation,
    small, the same rotation as x-hat's about x-bar, and its tilt has the sign the model's v'
    has: the linearization's f(x-bar) + A dx is the vehicle's own acceleration."""
    lqg = QuadrotorLqg(PRM, 1.0, QuadrotorLqgConfig(disturbance=None))  # the paper's 13 states
    x_hat = q.hover_state(np.array([2.0, 1.0, 1.0]), 0.0, PRM)
    x_hat[q.R] = _attitude(yaw_deg, *tilt)
    twin = x_hat.copy()
    twin[q.R] = _other_branch(x_hat[q.R])
    np.testing.assert_allclose(q.rotation(twin[q.R]), q.rotation(x_hat[q.R]), atol=1e-12)
    x_bar, _ = lqg.steady_state(x_hat)
    dx = lqg.deviation(x_hat, x_bar)
    np.testing.assert_allclose(lqg.deviation(twin, x_bar), dx, atol=1e-12)
    assert np.linalg.norm(dx[q.R]) < 0.2
    np.testing.assert_allclose(q.rotation(x_bar[q.R] + dx[q.R]), q.rotation(x_hat[q.R]), atol=1e-12)
    A, _ = q.dynamics_jacobians(x_bar, lqg.u_bar, PRM)
    linear, accel = (A @ dx)[q.V], q.dynamics(x_hat, lqg.u_bar, PRM)[q.V]  # f(x-bar) = 0
    assert linear @ accel > 0.99 * np.linalg.norm(linear) * np.linalg.norm(accel)  # the same way
    assert np.linalg.norm(linear) == pytest.approx(np.linalg.norm(accel), rel=0.02)
    for bin_yaw in (math.pi, -math.pi):  # the two bins of one heading: the same rotation
        x_bar_pm = q.hover_state(np.zeros(3), bin_yaw, PRM)
        dx_pm = lqg.deviation(x_hat, x_bar_pm)
        r_pm = bin_yaw * np.array([0.0, 0.0, 1.0]) + dx_pm[q.R]
        np.testing.assert_allclose(q.rotation(r_pm), q.rotation(x_hat[q.R]), atol=1e-12)


def test_the_deviation_is_the_plain_difference_away_from_pi():
    """Everywhere the branches do not meet, the deviation is x-hat - x-bar bit for bit."""
    lqg = QuadrotorLqg(PRM, 1.0, QuadrotorLqgConfig(disturbance=None))  # the paper's 13 states
    rng = np.random.default_rng(3)
    for yaw_deg in (0.0, 30.0, -90.0, 150.0):
        x_hat = q.hover_state(rng.normal(size=3), 0.0, PRM) + 0.05 * rng.normal(size=q.N_STATE)
        x_hat[q.R] = _attitude(yaw_deg, 0.1, -0.05)
        x_bar, _ = lqg.steady_state(x_hat)
        np.testing.assert_array_equal(lqg.deviation(x_hat, x_bar), x_hat - x_bar)


def test_axis_angle_near_picks_the_nearest_equivalent():
    r = np.array([0.01, 0.0, -3.13])
    near = q.axis_angle_near(r, np.array([0.0, 0.0, math.pi]))
    np.testing.assert_allclose(near, _other_branch(r))
    np.testing.assert_array_equal(q.axis_angle_near(r, np.array([0.0, 0.0, -math.pi])), r)
    np.testing.assert_array_equal(q.axis_angle_near(np.zeros(3), np.array([0.0, 0.0, math.pi])), np.zeros(3))


@pytest.mark.slow
@pytest.mark.parametrize("airframe", ["paper", "hummingbird"])
def test_every_heading_has_a_model_near_the_floor(airframe):
    """No heading bin on the circle without a linearized model, with the wind state (the Hummingbird's
    default) and the disturbance (every airframe's), from the floor to take-off height: each cell
    solved cold (no warm start), as the first cell a flight meets is. Before scipy's CARE fell
    back to an unbalanced solve, 15 (paper) and 84 (Hummingbird) of these 219 failed: a vehicle
    facing that way held where it was; with the disturbance's slow modes, 1-7 of them failed until
    the model folded the states only the priors tell apart and a failed cold solve fell back to
    Newton-Kleinman (QuadrotorLqg._cold_kalman)."""
    from companion.control.quadrotor_lqg import QuadrotorLqgConfig
    from companion.models.airframe import load_airframe
    from companion.models.wind import WindModel

    params, wind = load_airframe(airframe).params, WindModel()
    for yaw_bin in range(-36, 37):
        for z_cell in (-1, 0, 2):
            lqg = QuadrotorLqg(params, 1.0, QuadrotorLqgConfig(wind=wind))
            lqg._build((yaw_bin, 18, 1, z_cell))


# ----- the paper simulator keeps its attitude in the ball ------------------------------------------
def test_the_paper_simulator_yaws_through_pi_level_and_in_the_ball():
    """A yaw-rate command from a heading of 170 degrees: the heading passes pi, the attitude stays in
    |r| <= pi (J_r^-1 is singular at 2 pi), and the vehicle stays level and in place."""
    x0 = q.hover_state(np.array([2.0, 2.0, 1.5]), math.radians(170.0), PRM)
    sim = QuadrotorSim(PRM, config=PhysicsConfig(noise_scale=0.0, initial_state=tuple(x0)))
    u = np.array([0.0, 0.0, 1.0, PRM.hover_thrust_n])
    yaws = []
    for _ in range(60):  # 2 s
        sim.step_period(u)
        x = sim.state
        assert np.linalg.norm(x[q.R]) <= math.pi
        yaws.append(q.yaw_of(x[q.R]))
    assert min(yaws) < -2.5 and max(yaws) > 3.0  # through pi
    np.testing.assert_allclose(q.rotation(x[q.R])[:, 2], [0.0, 0.0, 1.0], atol=1e-9)  # level
    np.testing.assert_allclose(x[q.P], x0[q.P], atol=1e-6)
    # the rate lags its command by 1/k_w: the heading turned 2 - (1 - exp(-2 k_w)) / k_w rad
    turned = 2.0 - (1.0 - math.exp(-2.0 * PRM.k_w)) / PRM.k_w
    assert math.remainder(yaws[-1] - math.radians(170.0) - turned, 2 * math.pi) == pytest.approx(
        0.0, abs=1e-6
    )


@pytest.mark.parametrize(("yaw_deg", "expected_deg"), [(270.0, -90.0), (-540.0, 180.0), (180.0, 180.0)])
def test_the_paper_simulator_starts_at_any_heading_in_the_ball(yaw_deg, expected_deg):
    sim = QuadrotorSim(PRM, config=PhysicsConfig(start_yaw_rad=math.radians(yaw_deg)))
    r = sim.state[q.R]
    assert np.linalg.norm(r) <= math.pi + 1e-12
    np.testing.assert_allclose(
        q.rotation(r), Rotation.from_euler("z", expected_deg, degrees=True).as_matrix(), atol=1e-12
    )


# ----- --yaw ------------------------------------------------------------------------------------------
def test_yaw_is_a_physics_flag_of_sim_fly_sweep_and_batch():
    from companion.cli.batch import _physics
    from companion.cli.flights import harness_config
    from sim_vehicle.cli import physics_config

    parser = build_parser()
    for command in (["batch", "3-window"], ["fly", "3-window"], ["sweep", "3-window"], ["sim"]):
        assert parser.parse_args(command).yaw == 0.0
        assert parser.parse_args([*command, "--yaw", "-179"]).yaw == -179.0
    with pytest.raises(SystemExit):
        parser.parse_args(["batch", "3-window", "--yaw", "nan"])
    assert parser.parse_args(["sim", "--start-yaw", "90"]).yaw == 90.0  # the older name, on lqgo sim
    with pytest.raises(SystemExit):
        parser.parse_args(["batch", "3-window", "--start-yaw", "90"])
    assert physics_config(parser.parse_args(["sim", "--yaw", "180"])).start_yaw_rad == math.pi
    assert _physics(parser.parse_args(["batch", "3-window", "--yaw", "180"])).start_yaw_rad == math.pi
    assert harness_config(parser.parse_args(["fly", "3-window", "--yaw", "180"])).yaw_deg == 180.0


@pytest.mark.slow
def test_a_batch_states_the_heading_it_started_at(capsys):
    from strict_json import strict_loads

    from companion.cli import main

    assert main(["batch", "s-maze", "--runs", "1", "--workers", "1", "--yaw", "179", "--json"]) == 0
    stats = strict_loads(capsys.readouterr().out)
    assert stats["yaw_deg"] == 179.0 and stats["success_rate"] == 1.0 and stats["collisions_total"] == 0


# ----- flights from any heading, both backends ------------------------------------------------------
def _fly(mission, backend, airframe, yaw_deg, seed=0):
    """One in-process flight as ``lqgo batch --physics B --airframe A --yaw D`` flies it."""
    from companion.tools.batch import fly_job, job_for

    data, seed, noise, controller, config, physics = job_for(
        mission, seed, None, airframe, backend, WindConfig()
    )
    return fly_job(
        (data, seed, noise, controller, config, replace(physics, start_yaw_rad=math.radians(yaw_deg)))
    )


# the paper backend and rotorpy's Hummingbird with its airframe file: the 180-degree flights in every
# run, the rest slow; rotorpy's Hummingbird flown with the default `paper` airframe (the wrong drag
# and lag: slower and closer to the walls whatever the heading, 2 to 7 cm on 3-Window), slow
QUICK = {("paper", "paper", 180.0), ("rotorpy", "hummingbird", 180.0)}
FLIGHTS = [
    pytest.param(
        mission, backend, airframe, yaw, marks=() if (backend, airframe, yaw) in QUICK else pytest.mark.slow
    )
    for backend, airframe, headings in (
        ("paper", "paper", (180.0, 179.0, -179.0, 90.0)),
        ("rotorpy", "hummingbird", (180.0, 179.0, -179.0, 90.0)),
        ("rotorpy", "paper", (180.0, 90.0)),
    )
    for mission in ("3-window", "s-maze")
    for yaw in headings
]


@pytest.mark.slow
@pytest.mark.parametrize(("mission", "backend", "airframe", "yaw_deg"), FLIGHTS)
def test_a_vehicle_flies_the_mission_from_any_heading(mission, backend, airframe, yaw_deg):
    result = _fly(mission, backend, airframe, yaw_deg)
    assert result.goal_reached and result.status.value == "goal_reached"
    margin_m = 0.0 if (backend, airframe) == ("rotorpy", "paper") else 0.05
    assert result.collisions == 0 and result.min_clearance_m > margin_m


@pytest.mark.slow
def test_the_real_daemon_flies_a_backwards_start_without_an_airframe_file(tmp_path):
    """`lqgo fly 3-window --physics rotorpy --yaw 180`: the simulator and the companion as processes
    (the daemon a user runs, the default `paper` airframe: no file for this vehicle), facing backwards."""
    from companion.tools.harness import HarnessConfig, fly_end_to_end

    config = HarnessConfig(out_dir=tmp_path, quiet=True, physics="rotorpy", yaw_deg=180.0, record=False)
    summary = fly_end_to_end("3-window", config)
    assert summary["verdict"] == "SUCCESS", summary["verdict_detail"]
    assert summary["yaw_deg"] == 180.0 and summary["collisions"] == 0 and summary["goal_reached"]
