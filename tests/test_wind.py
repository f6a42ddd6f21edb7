"""sim_vehicle.physics.wind: mean wind plus Dryden gusts, and the paper backend flying in it."""

import math
import re
import subprocess
import sys

import numpy as np
import pytest

from companion.models import quadrotor as quad
from sim_vehicle.config import TURBULENCE_LEVELS, PhysicsConfig, WindConfig
from sim_vehicle.physics import QuadrotorSim
from sim_vehicle.physics import wind as W

PRM = quad.QuadrotorParams()
LEVELS = ("light", "moderate", "severe")
# The table of docs/wind.md at the clamped minimum altitude (1 m): sigma_u = sigma_v, sigma_w (m/s).
TABLE_AT_1M = {"light": (0.397, 0.2), "moderate": (0.795, 0.4), "severe": (1.192, 0.6)}


def series(config, seed=0, dt_s=0.25, n=80_000, start=(0.0, 0.0, 1.0), ground_velocity=(0.0, 0.0, 0.0)):
    """n winds of a WindField seen by a vehicle moving at a constant ground velocity."""
    field = W.WindField(config, seed, dt_s)
    p0, v = np.asarray(start, dtype=float), np.asarray(ground_velocity, dtype=float)
    return np.array([field.velocity_enu_mps(k * dt_s, p0 + k * dt_s * v) for k in range(n)])


def autocorrelation(x, lag_steps):
    """The sample autocorrelation of x at a (fractional, linearly interpolated) lag in steps."""
    x = x - x.mean()

    def at(k):
        return float(np.dot(x[: len(x) - k], x[k:]) / np.dot(x, x) * len(x) / (len(x) - k))

    lo = math.floor(lag_steps)
    return at(lo) + (lag_steps - lo) * (at(lo + 1) - at(lo))


# --- the model ------------------------------------------------------------------------------


def test_levels_cover_the_config_and_the_table_is_the_documented_one():
    assert tuple(W.TURBULENCE_W20_MPS) == TURBULENCE_LEVELS
    for level, (sigma_uv, sigma_w) in TABLE_AT_1M.items():
        p = W.dryden_parameters(level, 1.0)
        assert (p.sigma_u_mps, p.sigma_v_mps, p.sigma_w_mps) == pytest.approx(
            (sigma_uv, sigma_uv, sigma_w), abs=1e-3
        )
        assert (p.length_u_m, p.length_v_m, p.length_w_m) == pytest.approx((7.844, 7.844, 1.0), abs=1e-3)
    at_3m = W.dryden_parameters("light", 3.0)
    assert (at_3m.sigma_u_mps, at_3m.length_u_m, at_3m.length_w_m) == pytest.approx(
        (0.3927, 22.71, 3.0), abs=1e-3
    )
    assert W.dryden_parameters("moderate", 0.0) == W.dryden_parameters("moderate", W.MIN_ALTITUDE_M)
    assert W.dryden_parameters("none", 2.0).sigma_u_mps == 0.0
    with pytest.raises(ValueError):
        W.dryden_parameters("hurricane", 1.0)


@pytest.mark.parametrize("d", [1e-7, 1e-5, 2e-4, 0.01, 0.3, 2.0, 40.0])
def test_each_exact_step_keeps_the_stationary_covariance(d):
    """Why the gust std is sigma whatever dt, V and the altitude are: every step maps the
    stationary covariance onto itself, so varying steps never drift it."""
    a, b = W.first_order_step(d)
    assert a * a + b * b == pytest.approx(1.0, abs=1e-15)
    phi, c = W.second_order_step(d)
    p0 = W.SECOND_ORDER_P0
    np.testing.assert_allclose(phi @ p0 @ phi.T + c @ c.T, p0, atol=1e-15)
    assert W.SECOND_ORDER_OUTPUT @ p0 @ W.SECOND_ORDER_OUTPUT == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(phi, math.exp(-d) * np.array([[1.0, 0.0], [d, 1.0]]), atol=0)
    # the noise: the exact integral of the lags' impulse response (their continuous Lyapunov form)
    if d >= 0.01:
        s = np.linspace(0.0, d, 20_001)
        g = np.stack([np.exp(-s), s * np.exp(-s)])  # response to a unit impulse in y1, after time s
        q = np.trapezoid(g[:, None, :] * g[None, :, :], s, axis=2)
        np.testing.assert_allclose(c @ c.T, q, rtol=1e-5, atol=1e-12)


def test_mean_wind_only_is_constant():
    mean = (1.0, -0.5, 0.2)
    field = W.WindField(WindConfig(mean_enu_mps=mean), 3, 1 / 240)
    rng = np.random.default_rng(0)
    for k in range(200):
        np.testing.assert_array_equal(field.velocity_enu_mps(k / 240, rng.uniform(0, 3, 3)), mean)
    still = W.WindField(WindConfig(), 3, 1 / 240)
    np.testing.assert_array_equal(still.velocity_enu_mps(0.0, np.ones(3)), 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("level", LEVELS)
def test_gust_std_is_the_tables_over_a_long_run(level):
    """20 000 s, ~10 000 longitudinal correlation times: std within 3 % of the table, mean ~ 0."""
    mean = np.array([8.0, 0.0, 0.0])
    winds = series(WindConfig(tuple(mean), level), seed=11 + LEVELS.index(level), dt_s=0.25, n=80_000)
    sigma_uv, sigma_w = TABLE_AT_1M[level]
    np.testing.assert_allclose(winds.std(axis=0), [sigma_uv, sigma_uv, sigma_w], rtol=0.03)
    np.testing.assert_allclose(winds.mean(axis=0), mean, atol=0.03 * sigma_uv)


@pytest.mark.slow
def test_gust_std_at_the_physics_rate():
    """The same std at 240 Hz sub-steps (the exact discretization does not depend on dt)."""
    winds = series(WindConfig((8.0, 0.0, 0.0), "moderate"), seed=5, dt_s=1 / 240, n=240 * 1500)
    sigma_uv, sigma_w = TABLE_AT_1M["moderate"]
    std = winds.std(axis=0)
    np.testing.assert_allclose(std[:2], sigma_uv, rtol=0.06)  # ~1500 longitudinal correlation times
    assert std[2] == pytest.approx(sigma_w, rel=0.03)  # ~12 000 vertical ones


def test_same_seed_same_gusts_different_seed_different():
    config = WindConfig((1.0, 0.0, 0.0), "light")
    np.testing.assert_array_equal(series(config, seed=4, n=500), series(config, seed=4, n=500))
    assert not np.allclose(series(config, seed=4, n=500), series(config, seed=5, n=500))
    # a SeedSequence is as good as an int; the run's wind stream is child 2 of its SeedSequence
    child = np.random.SeedSequence(9).spawn(3)[2]
    np.testing.assert_array_equal(
        series(config, seed=child, n=50), series(config, seed=W.wind_seed_sequence(9), n=50)
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "mean, ground_velocity, airspeed",
    [
        ((4.0, 0.0, 0.0), (0.0, 0.0, 0.0), 4.0),  # hovering: swept at the wind speed
        ((0.0, 4.0, 0.0), (0.0, -2.0, 0.0), 6.0),  # north wind, flying upwind: V = |w - v|
        ((1.0, 1.0, 0.0), (1.0, 1.0, 0.0), W.MIN_AIRSPEED_MPS),  # drifting with the air: the floor
    ],
)
def test_time_correlation_is_the_scale_length_over_the_airspeed(mean, ground_velocity, airspeed):
    """Frozen turbulence swept past at V: at lag L/V the longitudinal autocorrelation is e^-1,
    the lateral and vertical ones (1 - 1/2) e^-1 (the Dryden forms), on the mean wind's axes."""
    dt_s = 0.05 if airspeed > 1.0 else 0.25
    winds = series(
        WindConfig(mean, "moderate"), seed=2, dt_s=dt_s, n=100_000, ground_velocity=ground_velocity
    )
    gusts = (winds - np.asarray(mean)) @ W.gust_axes(np.asarray(mean))  # on the (u, v, w) axes
    p = W.dryden_parameters("moderate", 1.0)
    expected = {0: math.exp(-1.0), 1: 0.5 * math.exp(-1.0), 2: 0.5 * math.exp(-1.0)}
    for axis, length in enumerate((p.length_u_m, p.length_v_m, p.length_w_m)):
        lag = length / airspeed / dt_s
        assert autocorrelation(gusts[:, axis], lag) == pytest.approx(expected[axis], abs=0.04), axis


def test_gust_axes_follow_the_mean_wind():
    np.testing.assert_allclose(
        W.gust_axes(np.array([3.0, 4.0, 1.0])), [[0.6, -0.8, 0], [0.8, 0.6, 0], [0, 0, 1]]
    )
    np.testing.assert_array_equal(W.gust_axes(np.zeros(3)), np.eye(3))  # no mean wind: u east, v north
    np.testing.assert_array_equal(W.gust_axes(np.array([0.0, 0.0, 2.0])), np.eye(3))
    winds = series(WindConfig((0.0, 0.0, 0.0), "light"), n=2000)  # turbulence in calm air still blows
    assert np.all(winds.std(axis=0) > 0.05)


def test_rejects_a_bad_step():
    with pytest.raises(ValueError):
        W.WindField(WindConfig(), 0, 0.0)


# --- the paper backend in wind --------------------------------------------------------------


def windy_sim(wind, x0, noise_scale=0.0, seed=0):
    config = PhysicsConfig(noise_scale=noise_scale, seed=seed, initial_state=tuple(x0), wind=wind)
    return QuadrotorSim(PRM, config=config)


def fly(sim, u, seconds):
    return [sim.step_period(np.asarray(u, dtype=float)) for _ in range(round(seconds * PRM.camera_rate_hz))]


@pytest.mark.slow
@pytest.mark.parametrize("wind", [(1.0, 0.0, 0.0), (0.6, -0.8, 0.0)])
def test_a_hovering_vehicle_drifts_downwind_to_the_wind_speed(wind):
    """Hover thrust, level, in a steady wind: m v' = -k_v (v - w), so v = w (1 - e^{-t/tau}),
    tau = m / k_v, and p = p0 + w (t - tau (1 - e^{-t/tau})): terminal airspeed zero."""
    p0 = np.array([5.0, 2.5, 1.0])
    sim = windy_sim(WindConfig(wind), quad.hover_state(p0, 0.4, PRM))
    w, tau = np.asarray(wind), PRM.mass_kg / PRM.k_v
    fly(sim, quad.hover_input(PRM), 10.0)
    t, decay = sim.time_s, math.exp(-sim.time_s / PRM.mass_kg * PRM.k_v)
    np.testing.assert_allclose(sim.state[quad.V], w * (1 - decay), atol=1e-9)
    np.testing.assert_allclose(sim.state[quad.P], p0 + w * (t - tau * (1 - decay)), atol=1e-8)
    fly(sim, quad.hover_input(PRM), 30.0)  # 12 time constants in all
    np.testing.assert_allclose(sim.state[quad.V], w, atol=1e-5)
    np.testing.assert_array_equal(sim.wind_enu_mps, w)


@pytest.mark.slow
def test_the_accelerometer_reads_the_drag_of_the_airspeed():
    wind, yaw = np.array([1.0, 0.0, 0.0]), 0.5
    sim = windy_sim(WindConfig(tuple(wind)), quad.hover_state(np.array([5.0, 2.5, 1.0]), yaw, PRM))
    frame = sim.step_period(quad.hover_input(PRM))
    imu, truth = frame.imu[-1], frame.truth[-1]
    x = truth.state
    R = quad.rotation(x[quad.R])
    expected = (np.array([0.0, 0.0, x[quad.PHI]]) - R.T @ (PRM.k_v * (x[quad.V] - wind))) / PRM.mass_kg
    np.testing.assert_allclose(imu.accel_flu_mps2, expected, atol=1e-12)
    np.testing.assert_allclose(imu.accel_flu_mps2, quad.observe(x, PRM, wind)[quad.Z_A], atol=1e-12)
    # at t ~ 0 the air pushes it east at k_v |w| / m = 0.3 m/s^2, read in the body frame (yaw 0.5)
    np.testing.assert_allclose(R @ imu.accel_flu_mps2 - [0, 0, PRM.gravity_mps2], [0.3, 0, 0], atol=0.02)
    fly(sim, quad.hover_input(PRM), 40.0)  # drifting with the air: no airspeed, no drag
    np.testing.assert_allclose(
        sim.step_period(quad.hover_input(PRM)).imu[-1].accel_flu_mps2[:2], 0, atol=1e-5
    )


def test_landed_in_wind_it_neither_slides_nor_reads_drag():
    config = PhysicsConfig(
        noise_scale=0.0, start_enu_m=(2.0, 3.0), wind=WindConfig((2.0, 1.0, 0.0), "severe")
    )
    sim = QuadrotorSim(PRM, config=config)
    frames = fly(sim, [0, 0, 0, 0.5 * PRM.hover_thrust_n], 2.0)
    assert sim.landed
    np.testing.assert_array_equal(sim.state[0:3], [2.0, 3.0, 0.0])
    # the floor's reaction to the weight, +g up, whatever the thrust below the hover's (a real IMU on the pad)
    np.testing.assert_allclose(frames[-1].imu[-1].accel_flu_mps2, [0, 0, PRM.gravity_mps2], atol=1e-12)


def test_wind_draws_from_its_own_stream():
    """Turning the wind on changes no motion or sensor noise: a landed vehicle (which the wind
    cannot move) gives bit-identical samples in still air and in severe gusts."""

    def samples(wind):
        sim = QuadrotorSim(PRM, config=PhysicsConfig(noise_scale=3.0, seed=8, wind=wind))
        frames = fly(sim, [0.1, 0, 0, 0.5 * PRM.hover_thrust_n], 1.0)
        return np.array(
            [np.r_[s.accel_flu_mps2, s.gyro_flu_radps, f.camera.b] for f in frames for s in f.imu]
        )

    np.testing.assert_array_equal(samples(WindConfig()), samples(WindConfig((1.0, 0.0, 0.0), "severe")))


def test_still_air_is_the_default_and_has_no_wind():
    sim = QuadrotorSim(PRM)
    assert sim.config.wind == WindConfig() and sim.config.wind.calm
    fly(sim, quad.hover_input(PRM), 0.2)
    np.testing.assert_array_equal(sim.wind_enu_mps, 0.0)


@pytest.mark.slow
def test_gusts_shake_a_hovering_vehicle_reproducibly():
    x0 = quad.hover_state(np.array([5.0, 2.5, 1.0]), 0.0, PRM)

    def run(seed):
        sim = windy_sim(WindConfig((1.0, 0.0, 0.0), "moderate"), x0, seed=seed)
        winds, states = [], []
        for _ in range(300):  # 10 s
            sim.step_period(quad.hover_input(PRM))
            winds.append(sim.wind_enu_mps)
            states.append(sim.state)
        return np.array(winds), np.array(states)

    winds, states = run(1)
    assert np.all(winds.std(axis=0) > 0.02) and not np.allclose(winds[:, 0], 1.0)
    # the drag follows the gusts: the vehicle drifts downwind (x up) and wanders across it
    assert states[-1, 0] > 5.5 and abs(states[-1, 1] - 2.5) > 1e-3
    again, _ = run(1)
    np.testing.assert_array_equal(winds, again)
    other, _ = run(2)
    assert not np.allclose(winds, other)


@pytest.mark.slow
def test_lqgo_sim_prints_the_wind_in_its_banner():
    proc = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sim", "--wind", "1", "0", "0", "--turbulence", "light"]
        + ["--duration", "1", "--port", "0"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"wind .*\(1, 0, 0\).*turbulence light", proc.stdout), proc.stdout
    assert "stopped at t=" in proc.stdout
