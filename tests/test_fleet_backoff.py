"""Backing off (companion.control.neighbours, the third rule between vehicles): a vehicle that backs
off for a waiting one of lower id goes back along its path, in its keep-right lane as on the path
itself, no lower than the top of its take-off (docs/results.md, fleets under delay and loss: the
lane's take-off slants, and its first segment with a heading began on the floor)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.control.controller import LqgObstacleController
from companion.control.neighbours import SharedPrediction, cruise_start_m, keep_right_lane, keep_right_path
from companion.geometry import ObstacleUnion
from companion.lqg import GuidingPath
from companion.models import quadrotor as quad
from mission.fleets import fleet_missions

PARAMS = quad.QuadrotorParams()
P_SMALL = np.diag(np.r_[np.full(6, 1e-4), np.full(7, 1e-6)])


def _hovering(
    vehicle: int, time_s: float, position: tuple[float, float, float], waiting: bool
) -> SharedPrediction:
    times = np.arange(0.0, 4.01, 0.2)
    mean = np.tile(np.array(position), (len(times), 1))
    cov = (0.01 + 0.001 * times)[:, None, None] * np.eye(3)
    return SharedPrediction(vehicle, time_s, 0.25, times, mean, cov, waiting)


def test_the_lanes_take_off_ends_where_the_paths_does():
    """The lane shifts the top of a vertical take-off to the right, so its first segment slants;
    the back-off's floor in the lane is that segment's end, not the floor under the start."""
    path = GuidingPath.of([[1.0, 5.0, 0.0], [1.0, 5.0, 1.2], [9.0, 5.0, 1.2], [9.0, 9.0, 1.2]], 3)
    lane = keep_right_path(path, ObstacleUnion.of([], dim=3), 0.6)
    np.testing.assert_allclose(lane.vertices[:2], keep_right_lane(path.vertices, 0.6)[:2])
    assert cruise_start_m(lane) == 0.0  # the slanting take-off has a heading of its own
    top_m = cruise_start_m(path, lane)
    assert top_m == pytest.approx(np.hypot(0.6, 1.2))
    np.testing.assert_allclose(lane.point_at(top_m), [1.0, 4.4, 1.2], atol=1e-9)


def test_backing_off_in_the_lane_goes_no_lower_than_the_top_of_the_take_off():
    """head-on-2's vehicle 2 0.3 m into its cruise in the lane (west-bound: right is north), vehicle
    1 waiting 2 m ahead of it: vehicle 2 backs off, and its target is at the top of its take-off
    (9, 5.6, 1.2), not on the lane's slanting take-off below it."""
    mission = fleet_missions("head-on-2")[1]
    controller = LqgObstacleController(mission, PARAMS)
    here = quad.hover_state(np.array([8.7, 5.6, 1.2]), np.pi, PARAMS)
    waiting = _hovering(1, 0.0, (6.7, 5.0, 1.2), waiting=True)
    for k in range(3):
        step = controller.step(here, P_SMALL, 0.1 * k, [replace(waiting, time_s=0.1 * k)])
        assert step.waiting and step.selection.safe
        assert step.target[2] == pytest.approx(1.2, abs=1e-6), step.target
    np.testing.assert_allclose(step.target, [9.0, 5.6, 1.2], atol=1e-6)
