"""The camera-loss failsafe as a controller (companion/control/failsafe.py), without I/O.

A straight path at 1.2 m over a 0.5 m table: the camera is lost above the table, so straight down
is not clear and the descent must back off along the flown path to the table's edge. Estimates
are set by hand (level hover states) to put the vehicle where each phase is decided.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.control.controller import LqgObstacleController
from companion.control.failsafe import CameraLossFailsafe, FailsafeConfig
from companion.models import quadrotor as quad
from companion.tools.inprocess import FlightStatus, InProcessConfig, fly_in_process
from mission.examples import resolve_mission
from mission.schema import parse_mission

PARAMS = quad.QuadrotorParams()
TABLE_HI_X = 6.0
MISSION = {
    "version": 1,
    "name": "table",
    "world": {
        "bounds": {"lo": [0.0, 0.0, 0.0], "hi": [10.0, 4.0, 3.0]},
        "robot_radius_m": 0.25,
        "obstacles": [{"type": "box", "lo": [4.0, 0.0, 0.0], "hi": [TABLE_HI_X, 4.0, 0.5]}],
    },
    "path": [[1.0, 2.0, 1.2], [3.0, 2.0, 1.2], [9.0, 2.0, 1.2]],
    "goal_tolerance_m": 0.3,
    "p_bar": 0.03,
    "noise_scale": 0.5,
}
CONFIG = FailsafeConfig(descend_after_s=3.0, descent_lookahead_m=0.3)
LOST_AT = np.array([5.0, 2.0, 1.2])  # above the table
P_SMALL = 1e-6 * np.eye(quad.N_STATE)


def estimate(position, velocity=(0.0, 0.0, 0.0)) -> np.ndarray:
    x = quad.hover_state(np.asarray(position, dtype=float), 0.0, PARAMS)
    x[quad.V] = velocity
    return x


@pytest.fixture
def controller() -> LqgObstacleController:
    mission, problems = parse_mission(MISSION)
    assert mission is not None, problems
    return LqgObstacleController(mission, PARAMS)


@pytest.fixture
def failsafe(controller: LqgObstacleController) -> CameraLossFailsafe:
    """A failsafe whose first step latched the camera loss at LOST_AT, vehicle time 10 s."""
    failsafe = CameraLossFailsafe(controller, CONFIG)
    failsafe.step(estimate(LOST_AT, (1.0, 0.0, 0.0)), P_SMALL, 10.0)
    return failsafe


def column_clear(controller: LqgObstacleController, top: np.ndarray, margin_m: float) -> bool:
    heights = np.arange(top[2], controller.robot_radius_m, -0.01)
    return all(controller.clearance_m(np.array([top[0], top[1], z])) > margin_m for z in heights)


def test_hold_targets_the_point_where_the_camera_was_lost(controller, failsafe) -> None:
    overshot = estimate(LOST_AT + [0.4, 0.0, 0.0], (0.8, 0.0, 0.0))  # carried on past it
    step = failsafe.step(overshot, P_SMALL, 11.0)
    np.testing.assert_allclose(step.target, LOST_AT, atol=1e-9)  # the flown path ends there
    np.testing.assert_allclose(step.u, controller.control_toward(overshot, LOST_AT))
    assert not step.descending and not step.on_floor and not step.disarm and step.descent_from_m is None
    behind = failsafe.step(estimate([3.5, 2.0, 1.2]), P_SMALL, 12.9)  # still holding at 2.9 s
    np.testing.assert_allclose(behind.target, LOST_AT, atol=1e-9)
    assert not behind.descending


def test_no_safe_target_keeps_the_last_safe_one(failsafe) -> None:
    lost = 1e2 * np.eye(quad.N_STATE)  # a covariance no target is safe with
    step = failsafe.step(estimate(LOST_AT + [0.2, 0.0, 0.0]), lost, 11.0)
    np.testing.assert_allclose(step.target, LOST_AT, atol=1e-9)  # the first step's pick


def test_a_failsafe_that_never_had_a_safe_target_holds_the_estimate(controller) -> None:
    failsafe = CameraLossFailsafe(controller, CONFIG)
    step = failsafe.step(estimate(LOST_AT), 1e2 * np.eye(quad.N_STATE), 10.0)
    np.testing.assert_allclose(step.target, LOST_AT)


def test_descent_backs_off_to_the_nearest_clear_column_then_goes_down(controller, failsafe) -> None:
    assert not column_clear(controller, LOST_AT, CONFIG.column_margin_m)  # straight down: the table
    step = failsafe.step(estimate(LOST_AT), P_SMALL, 13.01)
    top = step.descent_from_m
    assert step.descending and top is not None
    assert top[1:] == pytest.approx([2.0, 1.2]) and top[0] < LOST_AT[0]  # back along the flown path
    assert column_clear(controller, top, CONFIG.column_margin_m)
    # the nearest such point: one search step further forward, the column is not clear
    assert not column_clear(controller, top + [CONFIG.search_step_m + 1e-6, 0.0, 0.0], CONFIG.column_margin_m)
    np.testing.assert_allclose(step.target, LOST_AT + [-CONFIG.descent_lookahead_m, 0.0, 0.0], atol=1e-6)
    assert failsafe.step(estimate(LOST_AT), P_SMALL, 13.05).descent_from_m is None  # published once
    at_top = failsafe.step(estimate(top), P_SMALL, 20.0)
    np.testing.assert_allclose(at_top.target, top - [0.0, 0.0, CONFIG.descent_lookahead_m], atol=1e-6)
    near_floor = failsafe.step(estimate(top - [0.0, 0.0, 1.0]), P_SMALL, 25.0)
    np.testing.assert_allclose(near_floor.target, [top[0], top[1], 0.0], atol=1e-6)  # down to the floor
    assert not near_floor.on_floor


def test_on_the_floor_the_motors_idle_and_a_disarm_is_requested_every_retry_period(failsafe) -> None:
    on_floor = estimate([3.4, 2.0, 0.02])
    assert not failsafe.step(on_floor, P_SMALL, 11.0).on_floor  # holding: not landing yet
    failsafe.step(estimate(LOST_AT), P_SMALL, 13.01)  # the descent begins
    requests = []
    for time_s in (30.0, 30.1, 30.25, 30.35, 30.5):
        step = failsafe.step(on_floor, P_SMALL, time_s)
        assert step.on_floor and step.target is None
        np.testing.assert_array_equal(step.u, np.zeros(quad.N_INPUT))
        requests.append(step.disarm)
    assert requests == [True, False, False, True, False]  # at most one every disarm_retry_s (0.3 s)
    still_falling = failsafe.step(estimate([3.4, 2.0, 0.02], (0.0, 0.0, -0.5)), P_SMALL, 31.0)
    assert not still_falling.on_floor and not still_falling.disarm


def test_the_descent_goes_on_when_no_target_is_safe(controller, failsafe) -> None:
    """A dead-reckoned P only grows: with no safe target the descent goes on along its way (the
    flown path back to the column cleared when it began, then down) rather than hold in the air
    for ever, drifting as the estimate does."""
    top = failsafe.step(estimate(LOST_AT), P_SMALL, 13.01).descent_from_m
    lost = 1e2 * np.eye(quad.N_STATE)  # a covariance no target is safe with
    in_column = failsafe.step(estimate(top - [0.0, 0.0, 0.5]), lost, 20.0)
    lower = top - [0.0, 0.0, 0.5 + CONFIG.descent_lookahead_m]
    np.testing.assert_allclose(in_column.target, lower, atol=1e-6)
    assert in_column.descending and not in_column.on_floor
    beside = failsafe.step(estimate(top + [0.0, 0.5, -0.5]), lost, 20.1)  # 0.5 m off the column
    np.testing.assert_allclose(beside.target, lower, atol=1e-6)  # on down from its height
    backing_off = failsafe.step(estimate(LOST_AT + [-0.5, 0.3, 0.0]), lost, 20.2)  # beside the way back
    np.testing.assert_allclose(backing_off.target, LOST_AT - [0.5 + CONFIG.descent_lookahead_m, 0.0, 0.0])


def test_within_its_reach_the_descent_takes_the_column_clearest_of_the_obstacles(controller) -> None:
    """Dead reckoning drifts: within ``column_reach_m`` behind the hold the column whose clearance
    is largest (from ``column_wide_m`` up, all alike: the nearest of those), not the nearest clear
    one (``CONFIG``'s reach, 1 m, ends before the table's first clear column, 1.45 m back)."""
    config = replace(CONFIG, column_reach_m=2.0)
    failsafe = CameraLossFailsafe(controller, config)
    failsafe.step(estimate(LOST_AT, (1.0, 0.0, 0.0)), P_SMALL, 10.0)
    top = failsafe.step(estimate(LOST_AT), P_SMALL, 13.01).descent_from_m
    wide_m = config.column_wide_m - 1e-9  # the one found clears by column_wide_m, to rounding
    assert column_clear(controller, top, wide_m)
    assert not column_clear(controller, top + [config.search_step_m + 1e-6, 0.0, 0.0], wide_m)
    nearest = CameraLossFailsafe(controller, CONFIG)
    nearest.step(estimate(LOST_AT, (1.0, 0.0, 0.0)), P_SMALL, 10.0)
    assert nearest.step(estimate(LOST_AT), P_SMALL, 13.01).descent_from_m[0] > top[0] + 0.2


@pytest.mark.parametrize("seed", [0, 1])
def test_a_camera_lost_at_the_second_window_lands_clear_of_it(seed) -> None:
    """3-Window flown in process through the daemon's flight core; its camera frames stop for
    good 2.7 s after take-off (the vehicle at 1.5 m/s past the first window, heading into the
    second): the failsafe lands it clear of every wall, near where it held. With the old failsafe
    (3 s of hold, the nearest clear column, a descent target 0.3 m ahead, a hold off the column
    when no target was safe) both seeds touched the second wall on the descent."""
    mission, _ = resolve_mission("3-window")
    result = fly_in_process(mission, seed=seed, config=InProcessConfig(camera_lost_after_s=2.7))
    assert result.status is FlightStatus.LANDED and result.failsafes == 1, result
    assert result.collisions == 0 and result.min_clearance_m > 0.0, result
    assert result.final_position_m[2] < 0.05 and result.landed_from_hold_m < 1.0, result
    assert result.touchdown_error_m < 1.0, result
