"""Input limits in the selector (issue 13, the paper's other future work): the predicted input
u(t) = -L x_hat(t) + E c is affine in the target c, so its limits are half-spaces in c. Checked
against a Monte-Carlo of the closed loop's inputs, against the brute-force selection, and in flight."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.control.controller import ControllerConfig
from companion.control.quadrotor_lqg import QuadrotorLqg
from companion.lqg import InputLimits, discretize, select_target, time_grid
from companion.models import quadrotor as quad
from companion.models import wind as air
from companion.tools.batch import paper_selector
from companion.tools.inprocess import fly_in_process
from mission.examples import load_example, resolve_mission

PARAMS = quad.QuadrotorParams()
OPEN_FIELD = Path(__file__).resolve().parents[1] / "campaigns" / "open-field.json"
TIMES = time_grid(4.0, 0.05)
P_BAR = 0.01
START = np.array([1.0, 2.5, 1.0])
PATH = np.array([START, START + [6.0, 0.0, 0.0]])  # straight on, nothing in the way


@pytest.fixture(scope="module")
def cell():
    """The paper quadrotor's model at a hover (13 states: no wind), its u-bar and its limits."""
    lqg = QuadrotorLqg(PARAMS, 1.0)
    hover = air.hover_state(START, 0.0, PARAMS, None)
    model, x_bar = lqg.model_for(hover)
    return lqg, model, lqg.deviation(hover, x_bar)


def _sample_inputs(model, dx, target, runs, seed):
    """u(t) - u-bar of ``runs`` closed loops (Eq. 20, exactly discretized) from x = x_hat + e,
    e ~ N(0, P), at t = 0 and every grid time: (runs, T + 1, m)."""
    rng = np.random.default_rng(seed)
    F, G, W = discretize(model, TIMES[0])
    n = model.n
    L, E = model.lqr
    P = model.kalman[1]
    y = np.tile(np.concatenate([dx, dx]), (runs, 1))
    y[:, :n] += rng.multivariate_normal(np.zeros(n), P, size=runs)
    noise = np.linalg.cholesky(W + 1e-15 * np.eye(2 * n))
    inputs = [-y[:, n:] @ L.T + E @ target]
    for _ in TIMES:
        y = y @ F.T + G @ target + rng.standard_normal((runs, 2 * n)) @ noise.T
        inputs.append(-y[:, n:] @ L.T + E @ target)
    return np.stack(inputs, axis=1)


def test_the_predicted_input_is_the_closed_loops_mean_and_spread(cell):
    _, model, dx = cell
    target = START + [1.5, 0.5, 0.3]
    prediction = model.input_prediction(TIMES)
    mean = prediction.mean_offset(dx) + prediction.UG @ target
    sigma = np.sqrt(np.diagonal(prediction.cov(), axis1=1, axis2=2))
    runs = 4000
    u = _sample_inputs(model, dx, target, runs, seed=3)
    np.testing.assert_allclose(u[:, 0].mean(axis=0), mean[0], atol=1e-9)  # t = 0: x_hat is known
    assert np.all(sigma[0] == 0.0)
    z = (u[:, 1:].mean(axis=0) - mean[1:]) / (sigma[1:] / np.sqrt(runs))
    assert np.max(np.abs(z)) < 5.0  # the means agree within Monte-Carlo error (320 of them)
    ratio = u[:, 1:].std(axis=0) / sigma[1:]
    assert np.all((0.9 < ratio) & (ratio < 1.1))


@pytest.mark.slow
def test_a_target_kept_within_the_limits_breaks_them_at_most_p_bar_of_the_time(cell):
    """With the vehicle's own limits the binding one is the input commanded now (t = 0, known
    exactly); a tighter limit on the pitch rate's reversal (braking, later in the prediction) makes
    a chance constraint bind, where the Monte-Carlo must break it about p_bar of the time, no more."""
    lqg, model, dx = cell
    own = select_target(model, dx, PATH, [], P_BAR, dt=TIMES[0], input_limits=lqg.input_limits(dx))
    free = select_target(model, dx, PATH, [], P_BAR, dt=TIMES[0])
    assert free.path_param == pytest.approx(6.0)  # nothing in the way: the end of the path
    assert own.safe and 1.0 < own.path_param < 5.0  # the limits hold the target back
    braking = InputLimits(lqg.input_limits(dx).lo * [1.0, 0.1, 1.0, 1.0], lqg.input_limits(dx).hi)
    kept = select_target(model, dx, PATH, [], P_BAR, dt=TIMES[0], input_limits=braking)
    assert 0.2 < kept.path_param < own.path_param
    runs = 20000
    tolerance = 4 * np.sqrt(P_BAR / runs)
    for selection, limits in ((free, lqg.input_limits(dx)), (own, lqg.input_limits(dx)), (kept, braking)):
        u = _sample_inputs(model, dx, selection.target, runs, seed=5)
        broken = ((u > limits.hi) | (u < limits.lo)).mean(axis=0)  # (T + 1, m): how often, when
        worst = broken.max()
        if selection is free:
            assert worst > 0.5  # the unlimited target saturates the inputs
        else:
            assert worst <= P_BAR + tolerance, worst
    when, which = np.unravel_index(broken.argmax(), broken.shape)
    assert when > 0 and which == 1 and worst > P_BAR / 4  # the pitch rate, later: tight, not wildly safe


def test_continuous_and_brute_force_selection_agree_with_input_limits(cell):
    lqg, model, dx = cell
    for end in ([6.0, 0.0, 0.0], [2.0, 3.0, 0.5], [0.5, -0.5, 1.5]):
        path = np.array([START, START + end])
        kwargs = dict(dt=TIMES[0], input_limits=lqg.input_limits(dx))
        exact = select_target(model, dx, path, [], P_BAR, **kwargs)
        brute = select_target(model, dx, path, [], P_BAR, mode="bruteforce", spacing=0.005, **kwargs)
        assert exact.path_param == pytest.approx(brute.path_param, abs=0.006)


def test_limits_must_be_ordered():
    with pytest.raises(ValueError, match="lo < hi"):
        InputLimits([0.0, 1.0], [1.0, 1.0])


def _open_field():
    """3-Window's room without its walls: a straight 8 m run at 1 m, nothing in the way."""
    mission, _ = resolve_mission(str(OPEN_FIELD))
    assert not mission.world.obstacles and mission.name == "open-field"
    return mission


@pytest.mark.slow
def test_the_paper_selector_in_an_open_field_saturates_and_input_limits_stop_it():
    """The paper's selector takes the path's far end as its target when nothing is in the way:
    the commanded rates saturate (the vehicle flies the clamped input, not the LQR's). With input
    limits the target is held back until the predicted inputs fit: it arrives with (almost) none."""
    mission, paper = _open_field(), paper_selector(ControllerConfig())
    plain = [fly_in_process(mission, controller_config=paper, seed=s) for s in range(2)]
    limited = [
        fly_in_process(mission, controller_config=replace(paper, input_limits=True), seed=s) for s in range(2)
    ]
    assert all(r.goal_reached and r.collisions == 0 for r in limited)
    fraction = [
        sum(r.saturated_cycles for r in runs) / sum(r.cycles for r in runs) for runs in (plain, limited)
    ]
    assert fraction[0] > 0.05 and fraction[1] < fraction[0] / 5, fraction


@pytest.mark.slow
def test_3window_flies_the_same_with_input_limits_its_setpoints_never_saturate(three_window_in_process):
    """3-Window's windows keep every target within 2 m: no setpoint reaches the limits, and the
    limits (never binding) change nothing (docs/results.md)."""
    mission = load_example("3-window")
    plain, _ = three_window_in_process  # seed 0 with the default controller, shared (tests/conftest.py)
    limited = fly_in_process(mission, controller_config=ControllerConfig(input_limits=True), seed=0)
    assert plain.saturated_cycles == limited.saturated_cycles == 0 and plain.cycles > 100
    assert limited.min_clearance_m == plain.min_clearance_m and limited.goal_reached
