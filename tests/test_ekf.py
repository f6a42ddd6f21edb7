"""The EKF against a simulated true quadrotor (Section V-B-2): consistency, convergence, gating.

The truth is the paper's model integrated by RK4 at 240 Hz with motion noise sqrt(M dt) added
each step; the IMU (a, d, g, eta) is sampled at 60 Hz and the camera (b, rho) at 30 Hz, IMU first
within a frame, as on the wire. A hand-written hover controller flies from the EKF's estimate.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are
from scipy.stats import chi2

from companion.estimation import ekf as E
from companion.models import quadrotor as q
from companion.models.disturbance import DisturbanceModel
from companion.models.wind import WindModel

PARAMS = q.QuadrotorParams()
TRUTH_RATE_HZ = 240
STEPS_PER_IMU = 4  # 60 Hz
STEPS_PER_FRAME = 8  # 30 Hz camera frame
# NEES consistency tolerance: time-averaged NEES / n within these bounds (a consistent filter
# gives 1; the samples are time-correlated, so the bounds are wider than a chi-square interval).
NEES_RATIO_BOUNDS = (0.5, 1.6)
# Each state component within 3 sigma at least this often (independent Gaussian samples: 0.997;
# the errors of position and yaw are correlated over seconds, so a 10 s run holds few samples).
IN_3_SIGMA_FRACTION = 0.95

Reference = Callable[[float], tuple[np.ndarray, np.ndarray, float]]  # t -> (p_ref, v_ref, yaw_ref)


def _rk4(x: np.ndarray, u: np.ndarray, dt: float, params: q.QuadrotorParams = PARAMS) -> np.ndarray:
    f = lambda s: q.dynamics(s, u, params)  # noqa: E731
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def _hover_controller(x_hat: np.ndarray, p_ref: np.ndarray, v_ref: np.ndarray, yaw_ref: float) -> np.ndarray:
    """Cascaded PD on position, proportional on attitude: u = [w* (FLU, rad/s), phi* (N)]."""
    p, v, Rm = x_hat[q.P], x_hat[q.V], q.rotation(x_hat[q.R])
    m = PARAMS.mass_kg
    gravity = np.array([0.0, 0.0, PARAMS.gravity_mps2])
    a_des = 1.5 * (p_ref - p) + 2.0 * (v_ref - v) + gravity + PARAMS.k_v * v / m
    z_des = a_des / np.linalg.norm(a_des)
    y_des = np.cross(z_des, [math.cos(yaw_ref), math.sin(yaw_ref), 0.0])
    y_des /= np.linalg.norm(y_des)
    R_des = np.column_stack([np.cross(y_des, z_des), y_des, z_des])
    w_cmd = np.clip(5.0 * q.axis_angle(Rm.T @ R_des), -PARAMS.max_rate_radps, PARAMS.max_rate_radps)
    return np.append(w_cmd, m * float(a_des @ Rm[:, 2]))


def _state_error(x_true: np.ndarray, x_hat: np.ndarray) -> np.ndarray:
    """x - x_hat with the true attitude expressed in the estimate's axis-angle chart."""
    e = x_true - x_hat
    r = x_true[q.R]
    theta = np.linalg.norm(r)
    charts = [r * (1.0 + 2.0 * math.pi * k / theta) for k in (-1, 0, 1)] if theta > 0 else [r]
    e[q.R] = min((c - x_hat[q.R] for c in charts), key=np.linalg.norm)
    return e


@dataclass
class Run:
    times_s: np.ndarray
    errors: np.ndarray  # (frames, 13) at each camera frame after its updates
    covariances: np.ndarray  # (frames, 13, 13)
    filt: E.EKF

    def nees(self, after_s: float) -> np.ndarray:
        keep = self.times_s >= after_s
        pairs = zip(self.errors[keep], self.covariances[keep])
        return np.array([e @ np.linalg.solve(P, e) for e, P in pairs])

    def within_3_sigma(self, after_s: float) -> np.ndarray:
        keep = self.times_s >= after_s
        sigma = np.sqrt(np.diagonal(self.covariances[keep], axis1=1, axis2=2))
        return np.abs(self.errors[keep]) <= 3.0 * sigma


def simulate(
    filt: E.EKF,
    x0: np.ndarray,
    reference: Reference,
    duration_s: float,
    seed: int,
    noise_scale: float = 1.0,
    truth: q.QuadrotorParams = PARAMS,
    motion_noise_scale: float | None = None,
) -> Run:
    """Fly the truth (``truth``'s model: PARAMS, the filter's own, unless a test gives it model
    error; its motion noise at ``motion_noise_scale``, by default ``noise_scale``) from x0 after
    ``reference`` for ``duration_s``, filtering its sensors with ``filt``."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / TRUTH_RATE_HZ
    motion_std = np.sqrt(
        np.diag(PARAMS.M(noise_scale if motion_noise_scale is None else motion_noise_scale)) * dt
    )
    sensor_std = PARAMS.sensor_sigma(noise_scale)
    x = x0.copy()
    u = q.hover_input(PARAMS)
    start_s = filt.time_s
    times, errors, covs = [], [], []
    for k in range(1, round(duration_s * TRUTH_RATE_HZ) + 1):
        x = _rk4(x, u, dt, truth) + motion_std * rng.standard_normal(q.N_STATE)
        t = start_s + k * dt
        if k % STEPS_PER_IMU:
            continue
        z = q.observe(x, truth) + sensor_std * rng.standard_normal(q.N_OBS)
        filt.process(t, z[q.IMU_COMPONENTS], q.IMU_COMPONENTS, u)
        if k % STEPS_PER_FRAME:
            continue
        filt.process(t, z[q.CAMERA_COMPONENTS], q.CAMERA_COMPONENTS, u)
        p_ref, v_ref, yaw_ref = reference(t - start_s)
        u = _hover_controller(filt.x, p_ref, v_ref, yaw_ref)
        times.append(t - start_s)
        n = q.N_STATE  # the truth's states (the filter may carry the wind too)
        errors.append(_state_error(x, filt.x[:n]))
        covs.append(filt.P[:n, :n].copy())
    return Run(np.array(times), np.array(errors), np.array(covs), filt)


def _hold(p: np.ndarray, yaw: float) -> Reference:
    return lambda t: (p, np.zeros(3), yaw)


def _slow_manoeuvre(p0: np.ndarray) -> Reference:
    def ref(t: float) -> tuple[np.ndarray, np.ndarray, float]:
        w1, w2 = 0.4, 0.25
        p = p0 + np.array([0.6 * math.sin(w1 * t), 0.4 * (1 - math.cos(w1 * t)), 0.3 * math.sin(w2 * t)])
        v = np.array([0.6 * w1 * math.cos(w1 * t), 0.4 * w1 * math.sin(w1 * t), 0.3 * w2 * math.cos(w2 * t)])
        return p, v, 0.3 * math.sin(0.2 * t)

    return ref


def _assert_consistent(run: Run, after_s: float) -> None:
    ratio = float(run.nees(after_s).mean()) / q.N_STATE
    assert NEES_RATIO_BOUNDS[0] < ratio < NEES_RATIO_BOUNDS[1], f"mean NEES / n = {ratio:.2f}"
    fraction = run.within_3_sigma(after_s).mean(axis=0)
    assert np.all(fraction >= IN_3_SIGMA_FRACTION), f"within 3 sigma per component: {fraction.round(3)}"


HOVER_P = np.array([3.0, 2.0, 1.2])


@pytest.mark.parametrize("seed,yaw", [(0, 0.3), (1, -1.2), (2, math.pi - 0.01)])
def test_hover_is_consistent(seed: int, yaw: float) -> None:
    x0 = q.hover_state(HOVER_P, yaw, PARAMS)
    run = simulate(E.EKF.landed(HOVER_P, yaw, PARAMS), x0, _hold(HOVER_P, yaw), duration_s=8.0, seed=seed)
    _assert_consistent(run, after_s=1.0)
    assert np.linalg.norm(run.filt.x[q.R]) <= math.pi


def test_slow_manoeuvre_is_consistent() -> None:
    x0 = q.hover_state(HOVER_P, 0.0, PARAMS)
    run = simulate(E.EKF.landed(HOVER_P, 0.0, PARAMS), x0, _slow_manoeuvre(HOVER_P), duration_s=12.0, seed=3)
    _assert_consistent(run, after_s=1.0)
    assert np.abs(run.errors[run.times_s > 1.0][:, q.P]).max() < 0.05


def test_converges_from_a_poor_initial_guess() -> None:
    x0 = q.hover_state(HOVER_P, 0.5, PARAMS)
    guess = HOVER_P + np.array([0.4, -0.3, -0.5])  # and the yaw 0.4 rad off
    filt = E.EKF.landed(guess, 0.1, PARAMS, config=E.EkfConfig(prior_position_std_m=1.0))
    run = simulate(filt, x0, _hold(HOVER_P, 0.5), duration_s=6.0, seed=4)
    late = run.times_s > 3.0
    assert np.abs(run.errors[late][:, q.P]).max() < 0.03
    assert np.abs(run.errors[late][:, q.R]).max() < 0.03
    _assert_consistent(run, after_s=3.0)


def test_steady_state_position_covariance_matches_riccati() -> None:
    """At hover with noise-free measurements P converges near the CARE solution of Eq. 18."""
    x_bar, u_bar = q.hover_state(HOVER_P, 0.0, PARAMS), q.hover_input(PARAMS)
    filt = E.EKF.landed(HOVER_P, 0.0, PARAMS)
    z = q.observe(x_bar, PARAMS)
    for k in range(1, 301):  # 10 s
        filt.process(k / 30 - 1 / 60, z[q.IMU_COMPONENTS], q.IMU_COMPONENTS, u_bar)
        filt.process(k / 30, z[q.IMU_COMPONENTS], q.IMU_COMPONENTS, u_bar)
        filt.process(k / 30, z[q.CAMERA_COMPONENTS], q.CAMERA_COMPONENTS, u_bar)
    A, _ = q.dynamics_jacobians(x_bar, u_bar, PARAMS)
    H = q.observation_jacobian(x_bar, PARAMS)
    P_care = solve_continuous_are(A.T, H.T, PARAMS.M(), PARAMS.N())
    std_ekf = np.sqrt(np.diag(filt.position_cov()))
    std_care = np.sqrt(np.diag(P_care[q.P, q.P]))
    np.testing.assert_allclose(std_ekf, std_care, rtol=0.3)
    assert np.all((std_ekf > 1e-4) & (std_ekf < 0.05)), f"steady-state position std {std_ekf} m"


def _converged_filter() -> E.EKF:
    x0 = q.hover_state(HOVER_P, 0.0, PARAMS)
    return simulate(E.EKF.landed(HOVER_P, 0.0, PARAMS), x0, _hold(HOVER_P, 0.0), duration_s=2.0, seed=5).filt


def test_gating_rejects_a_gross_outlier() -> None:
    filt = _converged_filter()
    x_before, P_before = filt.x.copy(), filt.P.copy()
    z = q.observe(filt.x, PARAMS)[q.CAMERA_COMPONENTS]
    z[0] += 0.1  # b off by 0.1: ~30 cm at this depth, 50 sensor sigmas
    assert filt.update(z, q.CAMERA_COMPONENTS) is E.UpdateOutcome.GATED
    assert filt.counters.gated == 1
    np.testing.assert_array_equal(filt.x, x_before)
    np.testing.assert_array_equal(filt.P, P_before)
    z[0] -= 0.1 - 2 * PARAMS.sensor_sigma()[0]  # a 2-sigma deviation passes
    assert filt.update(z, q.CAMERA_COMPONENTS) is E.UpdateOutcome.APPLIED


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_measurement_is_rejected(bad: float) -> None:
    filt = _converged_filter()
    x_before, P_before, updates = filt.x.copy(), filt.P.copy(), filt.counters.updates
    z = q.observe(filt.x, PARAMS)[q.IMU_COMPONENTS]
    z[4] = bad
    assert filt.update(z, q.IMU_COMPONENTS) is E.UpdateOutcome.REJECTED
    assert (filt.counters.rejected, filt.counters.updates) == (1, updates)
    np.testing.assert_array_equal(filt.x, x_before)
    np.testing.assert_array_equal(filt.P, P_before)


def test_mask_and_index_list_are_equivalent() -> None:
    a, b = _converged_filter(), _converged_filter()
    mask = np.zeros(q.N_OBS, dtype=bool)
    mask[[q.Z_ETA, 0]] = True
    z = q.observe(a.x, PARAMS)[[0, q.Z_ETA]] + 0.001
    a.update(z, mask)
    b.update(z, [0, q.Z_ETA])
    np.testing.assert_allclose(a.x, b.x)
    with pytest.raises(ValueError, match="shape"):
        a.update(z[:1], [0, q.Z_ETA])
    with pytest.raises(ValueError, match="distinct indices"):
        a.update(z, [0, 13])


def test_late_measurement_is_dropped() -> None:
    filt = _converged_filter()
    z = q.observe(filt.x, PARAMS)[q.CAMERA_COMPONENTS]
    outcome = filt.process(filt.time_s - 0.1, z, q.CAMERA_COMPONENTS, q.hover_input(PARAMS))
    assert outcome is E.UpdateOutcome.LATE and filt.counters.late == 1


def test_camera_fix_inverts_the_camera_model() -> None:
    rng = np.random.default_rng(6)
    for _ in range(20):
        p = np.array([rng.uniform(0, 10), rng.uniform(0, 5), rng.uniform(0, 2.5)])
        z = q.observe(q.hover_state(p, 0.0, PARAMS), PARAMS)
        np.testing.assert_allclose(q.position_from_camera(z[q.Z_B], z[q.Z_RHO], PARAMS), p, atol=1e-9)


def test_camera_fix_covariance_is_consistent() -> None:
    rng = np.random.default_rng(7)
    p = np.array([2.0, 3.0, 0.5])
    z = q.observe(q.hover_state(p, 0.0, PARAMS), PARAMS)[:3]
    sigma = PARAMS.sensor_sigma()[:3]
    nees = []
    for _ in range(400):
        zn = z + sigma * rng.standard_normal(3)
        filt = E.EKF.from_camera(zn[:2], zn[2], 0.0, PARAMS)
        e = p - filt.x[q.P]
        nees.append(e @ np.linalg.solve(filt.position_cov(), e))
    assert np.mean(nees) == pytest.approx(3.0, rel=0.15)
    assert np.mean(np.array(nees) < chi2.ppf(0.99, 3)) > 0.97


@pytest.mark.parametrize("r", [[0.0, 0.0, math.pi + 0.2], [2.0, -2.5, 1.0], [0.1, 0.2, 9.0]])
def test_attitude_wrap_keeps_the_rotation(r: list[float]) -> None:
    r = np.array(r)
    wrapped, J = E.wrap_axis_angle(r)
    assert np.linalg.norm(wrapped) <= math.pi
    np.testing.assert_allclose(wrapped, q.axis_angle(q.rotation(r)), atol=1e-9)
    eps = 1e-6

    def wrapped_at(point: np.ndarray) -> np.ndarray:
        return E.wrap_axis_angle(point)[0]

    J_fd = np.column_stack(
        [(wrapped_at(r + eps * e) - wrapped_at(r - eps * e)) / (2 * eps) for e in np.eye(3)]
    )
    np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_prediction_matches_fine_rk4() -> None:
    """One 1/60 s prediction of a manoeuvring state is within 10 % of the per-step motion noise."""
    x = q.hover_state(HOVER_P, 0.3, PARAMS)
    x[q.V], x[q.R], x[q.W] = [0.5, -0.3, 0.2], [0.1, -0.15, 0.3], [0.5, -0.5, 0.3]
    u = np.array([1.0, -0.5, 0.2, 5.5])
    filt = E.EKF(x, np.eye(q.N_STATE) * 1e-4, 0.0, PARAMS, config=PAPER_STATES)
    filt.predict(1 / 60, u)
    x_ref = x.copy()
    for _ in range(50):
        x_ref = _rk4(x_ref, u, 1 / 60 / 50)
    noise_std = np.sqrt(np.diag(PARAMS.M()) / 60)
    assert np.max(np.abs(filt.x - x_ref) / noise_std) < 0.1


def test_floor_contact_keeps_a_landed_vehicle_at_rest():
    """On the floor with idle motors the filter neither falls through the floor nor drifts: its
    accelerometer reads the floor's reaction (+g up, as a real IMU on the pad), not the thrust."""
    params = q.QuadrotorParams()
    ekf = E.EKF.landed(np.array([2.0, 1.0, 0.0]), 0.3, params, time_s=0.0)
    idle = np.zeros(4)
    z = q.observe(q.hover_state(np.array([2.0, 1.0, 0.0]), 0.3, params), params)  # a = (0, 0, g)
    for k in range(1, 61):  # 1 s at 60 Hz
        ekf.process(k / 60.0, z[3:], np.arange(3, 13), idle)
    assert ekf.x[2] == 0.0 and np.allclose(ekf.x[3:6], 0.0)
    assert abs(ekf.x[12]) < 0.5  # the idle thrust: the model's, which the floor's reaction does not move
    assert (ekf.counters.gated, ekf.counters.resets) == (0, 0)
    assert np.all(np.linalg.eigvalsh(ekf.P) > 0)


def test_the_floor_teaches_no_thrust_scale():
    """20 s on the floor, idle and then spooled up to 80 % of the hover thrust (an autopilot's
    arming and spool-up): the accelerometer reads +g throughout, which says nothing of the thrust
    or of how heavy the vehicle is. The filter rests (no gated update, no reset) and its thrust
    scale is still the prior's, mean and spread: a heavier vehicle is found in the air, not
    guessed from the floor (where the thrust it read as the weight taught scales of 0.04-0.87 on
    the real ArduCopter, and a contact at the first window)."""
    config = E.EkfConfig(disturbance=DisturbanceModel())
    ekf = E.EKF.landed(np.array([2.0, 1.0, 0.0]), 0.3, PARAMS, time_s=0.0, config=config)
    scale = config.layout.scale
    z = q.observe(q.hover_state(np.array([2.0, 1.0, 0.0]), 0.3, PARAMS), PARAMS)
    spooled = np.array([0.0, 0.0, 0.0, 0.8 * PARAMS.hover_thrust_n])
    for k in range(1, 1201):
        u = np.zeros(4) if k <= 600 else spooled
        ekf.process(k / 60.0, z[3:], np.arange(3, 13), u)
    assert (ekf.counters.gated, ekf.counters.resets) == (0, 0)
    assert ekf.x[2] == 0.0 and np.allclose(ekf.x[3:6], 0.0)
    assert ekf.x[12] == pytest.approx(0.8 * PARAMS.hover_thrust_n, abs=0.05)  # the model's thrust
    assert ekf.x[scale] == pytest.approx(1.0, abs=1e-6)
    assert ekf.P[scale, scale] == pytest.approx(DisturbanceModel().scale_std ** 2, rel=1e-6)


# ----- gating that never starves the filter (issue 10, item 4) ---------------------------------
PAPER_STATES = E.EkfConfig(wind=None)  # the paper's 13 states: model error shows in the gating
WIND_STATES = E.EkfConfig(wind=WindModel())  # and the wind (companion.models.wind)
NO_INFLATION = E.EkfConfig(inflate_after_gated=10**9, wind=None)  # gate, then reset, as before


def test_a_consistent_filter_neither_inflates_nor_resets() -> None:
    x0 = q.hover_state(HOVER_P, 0.3, PARAMS)
    run = simulate(E.EKF.landed(HOVER_P, 0.3, PARAMS), x0, _slow_manoeuvre(HOVER_P), duration_s=8.0, seed=8)
    counters = run.filt.counters
    assert (counters.gated, counters.inflations, counters.resets) == (0, 0, 0)
    assert all(h.nis_mean < 1.5 for h in run.filt._health.values())  # 1 when consistent
    assert run.filt.process_noise_scale < 1.5  # M is the model's own when it is right


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_process_noise_grows_to_match_the_innovations_of_an_understated_motion_noise(seed: int) -> None:
    """The truth's motion noise at 3x the model's standard deviation (9x its variance): the camera's
    innovations are too large for P, and the adapted M brings the estimate's NEES back towards its
    dimension (to within the dead band), where the model's fixed M leaves P over-confident."""
    x0 = q.hover_state(HOVER_P, 0.3, PARAMS)
    runs = {
        name: simulate(
            E.EKF.landed(HOVER_P, 0.3, PARAMS, config=config),
            x0,
            _slow_manoeuvre(HOVER_P),
            duration_s=12.0,
            seed=seed,
            motion_noise_scale=3.0,
        )
        for name, config in (("adapted", E.EkfConfig()), ("fixed", E.EkfConfig(noise_adapt_gain=0.0)))
    }
    adapted, fixed = runs["adapted"], runs["fixed"]
    assert fixed.filt.process_noise_scale == 1.0
    assert 2.0 < adapted.filt.process_noise_scale <= E.EkfConfig().noise_adapt_max_scale
    nees = {name: float(run.nees(after_s=4.0).mean()) / q.N_STATE for name, run in runs.items()}
    assert nees["fixed"] > 3.0, nees  # over-confident without the adaptation
    assert NEES_RATIO_BOUNDS[0] < nees["adapted"] < 0.5 * nees["fixed"], nees  # at least halved


def _under_heavy_drag(**configs: E.EkfConfig) -> dict[str, Run]:
    """The slow manoeuvre flown with four times the model's drag, filtered by each config."""
    heavy = replace(PARAMS, k_v=4.0 * PARAMS.k_v)
    x0 = q.hover_state(HOVER_P, 0.0, PARAMS)
    return {
        name: simulate(
            E.EKF.landed(HOVER_P, 0.0, PARAMS, config=config),
            x0,
            _slow_manoeuvre(HOVER_P),
            12.0,
            0,
            truth=heavy,
        )
        for name, config in configs.items()
    }


@pytest.mark.slow
def test_under_model_error_the_filter_inflates_and_keeps_measuring_where_it_used_to_reset() -> None:
    """Four times the drag in the truth (a real airframe differs from the model that much), in
    the 13-state filter: the old rule gates dozens of updates and resets; the new one inflates
    P a few times instead."""
    runs = _under_heavy_drag(new=PAPER_STATES, old=NO_INFLATION)
    new, old = runs["new"].filt.counters, runs["old"].filt.counters
    assert old.gated >= 30 and old.resets >= 1  # what the flights against rotorpy showed
    assert new.resets == 0 and new.inflations >= 1 and new.gated < old.gated
    late = runs["new"].times_s > 1.0
    error_m = {name: np.abs(run.errors[late][:, q.P]).max() for name, run in runs.items()}
    assert error_m["new"] < 0.08 and error_m["old"] > 0.1
    assert runs["new"].nees(1.0).mean() < runs["old"].nees(1.0).mean()


@pytest.mark.slow
def test_the_wind_state_absorbs_a_drag_model_error_the_paper_states_gate() -> None:
    """The same four-fold drag error: with the wind as a state the accelerometer's extra drag is
    explained (as a wind) instead of gated, and the position stays as good."""
    runs = _under_heavy_drag(wind=WIND_STATES, paper=PAPER_STATES)
    wind, paper = runs["wind"].filt.counters, runs["paper"].filt.counters
    assert wind.resets == 0 and wind.gated < paper.gated, (wind, paper)
    late = runs["wind"].times_s > 1.0
    assert np.abs(runs["wind"].errors[late][:, q.P]).max() < 0.08


def test_an_inconsistent_accelerometer_does_not_cost_the_other_sensors_of_its_message() -> None:
    filt = _converged_filter()
    twin = copy.deepcopy(filt)
    z = q.observe(filt.x, PARAMS)
    z[q.Z_A][0] += 3.0  # a_x 3 m/s^2 off (60 sigma): drag the model does not know
    z[q.Z_ETA] += 0.01  # the altimeter 1 cm higher
    updates = filt.counters.updates
    assert filt.update(z[q.IMU_COMPONENTS], q.IMU_COMPONENTS) is E.UpdateOutcome.APPLIED
    assert (filt.counters.gated, filt.counters.updates - updates) == (1, 3)  # a gated; d, g, eta applied
    for sensor in (q.Z_D, q.Z_G, [q.Z_ETA]):  # what the twin does with the three good sensors alone
        components = np.arange(q.N_OBS)[sensor]
        assert twin.update(z[components], components) is E.UpdateOutcome.APPLIED
    np.testing.assert_allclose(filt.x, twin.x, atol=1e-12)
    np.testing.assert_allclose(filt.P, twin.P, atol=1e-15)


def test_a_jump_of_the_truth_is_taken_after_a_few_inflations_not_a_reset() -> None:
    filt = _converged_filter()
    moved = q.hover_state(filt.x[q.P] + np.array([0.2, 0.0, 0.0]), 0.0, PARAMS)  # 20 cm, ~40 sigma
    z, u = q.observe(moved, PARAMS), q.hover_input(PARAMS)
    outcomes = []
    for k in range(1, 31):  # 1 s of noise-free frames of the moved vehicle
        t = filt.time_s + 1 / 30
        filt.process(t - 1 / 60, z[q.IMU_COMPONENTS], q.IMU_COMPONENTS, u)
        filt.process(t, z[q.IMU_COMPONENTS], q.IMU_COMPONENTS, u)
        outcomes.append(filt.process(t, z[q.CAMERA_COMPONENTS], q.CAMERA_COMPONENTS, u))
    # Two outliers, as far as anyone can tell yet; from the third gated frame on, P is inflated (x4
    # each, never past the prior) and the 40-sigma jump is taken long before the old rule's reset.
    first = outcomes.index(E.UpdateOutcome.APPLIED)
    assert outcomes[:first] == [E.UpdateOutcome.GATED] * first and first <= 6
    assert filt.counters.inflations == first - filt.config.inflate_after_gated + 2
    assert filt.counters.resets == 0
    assert np.linalg.norm(filt.x[q.P] - moved[q.P]) < 0.02


def test_absurd_measurements_in_a_row_end_in_a_counted_reset_with_its_reason() -> None:
    filt = _converged_filter()
    config = filt.config
    z = q.observe(filt.x, PARAMS)[q.CAMERA_COMPONENTS]
    z[:2] = 50.0  # b far outside the image: no inflation makes it consistent
    outcomes = [filt.update(z, q.CAMERA_COMPONENTS) for _ in range(config.reset_after_gated)]
    assert outcomes == [E.UpdateOutcome.GATED] * (config.reset_after_gated - 1) + [E.UpdateOutcome.APPLIED]
    counters = filt.counters
    assert (counters.resets, counters.resets_gated, counters.resets_by_group) == (1, 1, {"camera": 1})
    assert counters.inflations == config.reset_after_gated - config.inflate_after_gated
    (reset,) = filt.take_resets()
    assert (reset.group, reset.cause, reset.gated_in_row) == ("camera", "gated", config.reset_after_gated)
    assert reset.nis > chi2.ppf(config.gate_probability, 3) and reset.nis_mean > 3.0  # 1 when consistent
    assert reset.describe().startswith(f"EKF reset at t={filt.time_s:.3f} s: camera gated (15 in a row, NIS")
    assert filt.take_resets() == []


def test_a_non_finite_prediction_keeps_the_last_good_estimate_and_resets() -> None:
    filt = _converged_filter()
    x_before, t_next = filt.x.copy(), filt.time_s + 1 / 60
    filt.predict(t_next, np.array([math.nan, 0.0, 0.0, PARAMS.hover_thrust_n]))
    np.testing.assert_array_equal(filt.x, x_before)
    assert filt.time_s == t_next and np.all(np.isfinite(filt.P))
    prior = filt.config.prior_cov()
    np.testing.assert_array_equal(filt.P[:6, :6], prior[:6, :6])  # position, velocity: the prior
    filt.reset("exception in process: ValueError: test")
    assert [(r.group, r.cause) for r in filt.take_resets()] == [
        ("prediction", "non-finite"),
        ("outside", "exception in process: ValueError: test"),
    ]
    assert (filt.counters.resets, filt.counters.resets_non_finite) == (2, 1)


def _steps(p0: np.ndarray, period_s: float = 1.5) -> Reference:
    """A target 1.3 m away, to one side then the other, every ``period_s``: rate steps of 1-3 rad/s."""

    def ref(t: float) -> tuple[np.ndarray, np.ndarray, float]:
        side = 1.0 if int(t // period_s) % 2 else -1.0
        return p0 + side * np.array([1.0, -0.8, 0.3]), np.zeros(3), 0.0

    return ref


@pytest.mark.parametrize("seed", [0, 1])
def test_a_slower_rate_loop_than_the_file_costs_no_gyro_update(seed: int) -> None:
    """ArduCopter's shaped rates respond at about 13 1/s where the file says k_w = 20: the rate
    loop's error is in the filter's process noise (EkfConfig.rate_response_rel_std), so the gyro is
    never gated for it and the filter stays consistent. Without it (0): ~100 gated in 9 s, NEES / n ~4."""
    x0 = q.hover_state(HOVER_P, 0.0, PARAMS)
    filt = E.EKF.landed(HOVER_P, 0.0, PARAMS)
    run = simulate(filt, x0, _steps(HOVER_P), duration_s=9.0, seed=seed, truth=replace(PARAMS, k_w=12.0))
    assert (run.filt.counters.gated, run.filt.counters.resets) == (0, 0)
    _assert_consistent(run, after_s=1.0)
