"""Backing off (companion.control.neighbours, the third rule between vehicles), as the two failures
of windows-4 under 100 ms of delay showed it (docs/results.md, fleets under delay and loss): a
vehicle that backs off goes back along its path, in its keep-right lane as on the path itself, no
lower than the top of its take-off (the lane's take-off slants, and its first segment with a
heading began on the floor); it does not back off for one that is going back itself; and one that
cannot back off (boxed in) is backed off for by the one waiting for it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.control.controller import LqgObstacleController
from companion.control.neighbours import (
    NeighbourConfig,
    Neighbours,
    SharedPrediction,
    cruise_start_m,
    keep_right_lane,
    keep_right_path,
)
from companion.geometry import ObstacleUnion
from companion.lqg import GuidingPath
from companion.models import quadrotor as quad
from mission.fleets import fleet_missions

PARAMS = quad.QuadrotorParams()
P_SMALL = np.diag(np.r_[np.full(6, 1e-4), np.full(7, 1e-6)])


def _flying(
    vehicle: int,
    time_s: float,
    position: tuple[float, float, float],
    velocity_xy: tuple[float, float],
    waiting: bool,
) -> SharedPrediction:
    """A prediction from ``position`` at ``velocity_xy`` (m/s) over 4 s."""
    times = np.arange(0.0, 4.01, 0.2)
    mean = np.array(position) + times[:, None] * np.array([*velocity_xy, 0.0])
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
    waiting = _flying(1, 0.0, (6.7, 5.0, 1.2), (0.0, 0.0), waiting=True)
    for k in range(3):
        step = controller.step(here, P_SMALL, 0.1 * k, [replace(waiting, time_s=0.1 * k)])
        assert step.waiting and step.selection.safe
        assert step.target[2] == pytest.approx(1.2, abs=1e-6), step.target
    np.testing.assert_allclose(step.target, [9.0, 5.6, 1.2], atol=1e-6)


def test_one_that_goes_back_is_going_back_and_not_backed_off_for_while_it_makes_room():
    """Vehicle 3 east-bound, vehicle 1 waiting 2 m ahead of it: going back (east, away from 3) it
    is named by ``going_back``, holding or coming on it is not; one making room for vehicle 3 is
    not backed off for, the others are."""
    here, east, config = np.array([3.0, 5.0, 1.2]), np.array([1.0, 0.0]), NeighbourConfig()
    holding = _flying(1, 10.0, (5.0, 5.0, 1.2), (0.0, 0.0), waiting=True)
    coming = _flying(1, 10.0, (5.0, 5.0, 1.2), (-0.2, 0.0), waiting=True)
    going_back = _flying(1, 10.0, (5.0, 5.0, 1.2), (0.2, 0.0), waiting=True)
    for p, back in ((holding, False), (coming, False), (going_back, True)):
        near = Neighbours.of([p])
        assert near.going_back(3, here, east, 10.0, config) == (frozenset({1}) if back else frozenset())
        assert not near.going_back(1, here, east, 10.0, config)  # of lower id only
        assert near.yielding_to(3, here, east, 10.0, config) == {1}
        assert not near.yielding_to(3, here, east, 10.0, config, making_room=frozenset({1}))


def test_one_of_higher_id_waiting_and_still_for_boxed_in_s_is_boxed_in():
    """Vehicle 3 waiting and still from t = 10 s by its own stamps: boxed in (for vehicle 1) once
    ``boxed_in_s`` have passed, not before; a prediction that moves starts the count again; vehicle
    1's "boxed in" never names one of lower id than 1."""
    config, since = NeighbourConfig(), {}
    for t in 10.0 + 0.125 * np.arange(18):  # exact in binary: 12.0 is 12.0
        near = Neighbours.of([_flying(3, t, (5.0, 5.0, 1.2), (0.0, 0.0), waiting=True)])
        since = near.still_waiting(since)
        assert near.boxed_in(1, since, config) == (frozenset({3}) if t >= 12.0 else frozenset())
        assert not near.boxed_in(4, since, config)
    moving = Neighbours.of([_flying(3, 12.25, (5.0, 5.0, 1.2), (0.2, 0.0), waiting=True)])
    assert moving.still_waiting(since) == {}


def test_a_waiting_vehicle_backs_off_for_a_boxed_in_one_of_higher_id():
    """head-on-2's vehicle 1 (east-bound) in its lane at x = 5 m, vehicle 2 waiting and still 0.8 m
    ahead of it (it should back off and cannot): vehicle 1 waits where it is until vehicle 2 has
    been stuck for ``boxed_in_s``, then backs off west for it (the lock-up of windows-4 seed 6 at
    100 ms at 2fc9408: vehicle 3 boxed in at the west window, vehicle 1 waiting in front of it)."""
    mission = fleet_missions("head-on-2")[0]
    controller = LqgObstacleController(mission, PARAMS)
    here = quad.hover_state(np.array([5.0, 4.4, 1.2]), 0.0, PARAMS)
    boxed_in_s = controller.config.neighbours.boxed_in_s
    for t in 0.125 * np.arange(int(boxed_in_s / 0.125) + 5):
        stuck = _flying(2, t, (5.8, 4.5, 1.2), (0.0, 0.0), waiting=True)
        step = controller.step(here, P_SMALL, t, [stuck])
        assert step.waiting
        if t < boxed_in_s:
            assert step.target[0] > 4.9, (t, step.target)
    assert step.selection.safe and step.target[0] < 4.5, step.target


def test_a_vehicle_with_no_room_behind_it_goes_on_once_the_one_it_waits_for_goes_back():
    """head-on-2's vehicle 2 at the top of its take-off (no way back), vehicle 1 waiting 1.6 m
    ahead of it: vehicle 2 backs off for it (and cannot); once it has had no room for
    ``boxed_in_s`` and vehicle 1 goes back (west, away from it), vehicle 2 no longer backs off for
    it and flies on, west along its lane."""
    mission = fleet_missions("head-on-2")[1]
    controller = LqgObstacleController(mission, PARAMS)
    here = quad.hover_state(np.array([9.0, 5.6, 1.2]), np.pi, PARAMS)
    boxed_in_s = controller.config.neighbours.boxed_in_s
    for t in 0.125 * np.arange(int(boxed_in_s / 0.125) + 1):
        step = controller.step(here, P_SMALL, t, [_flying(1, t, (7.4, 5.0, 1.2), (0.0, 0.0), waiting=True)])
        assert step.waiting and np.linalg.norm(step.target - here[quad.P]) < 0.05, (t, step.target)
    t += 0.125
    going_back = _flying(1, t, (7.4, 5.0, 1.2), (-0.2, 0.0), waiting=True)
    step = controller.step(here, P_SMALL, t, [going_back])
    assert step.selection.safe and step.target[0] < 8.5, step.target
