"""Many vehicles (issue 13, parts 2 and 4): the predictions they share, how a neighbour becomes a
moving obstacle (fresh, stale, silent), the keep-right rule, and fleets flown in process in
lock-step with true inter-vehicle contacts. The rules between vehicles: keep right, the lower id's
right of way, backing off for a waiting one."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from companion.control.controller import ControllerConfig, LqgObstacleController
from companion.control.neighbours import (
    NeighbourConfig,
    SharedPrediction,
    encountered,
    gives_way,
    keep_right_lane,
    keep_right_path,
    neighbour_obstacle,
    neighbour_obstacles,
)
from companion.models import quadrotor as quad
from companion.tools.fleet import fly_fleet_in_process, vehicle_physics
from companion.tools.inprocess import InProcessConfig
from mission.examples import example_mission
from mission.fleets import fleet_missions, fleet_names, is_fleet
from mission.schema import parse_mission
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.physics.collision import VehicleContacts

pytestmark = pytest.mark.slow
PARAMS = quad.QuadrotorParams()


def _prediction(vehicle=2, time_s=10.0, position=(5.0, 5.0, 1.2), velocity=(0.0, 0.0, 0.0)):
    times = np.arange(0.0, 4.01, 0.2)
    mean = np.array(position) + times[:, None] * np.array(velocity)
    cov = (0.01 + 0.001 * times)[:, None, None] * np.eye(3)
    return SharedPrediction(vehicle, time_s, 0.25, times, mean, cov)


def test_a_shared_prediction_round_trips_compactly():
    p = _prediction(velocity=(0.5, -0.2, 0.0))
    wire = p.to_json()
    back = SharedPrediction.from_json(wire)
    assert back.vehicle == 2 and back.time_s == 10.0 and back.radius_m == 0.25
    np.testing.assert_allclose(back.mean_m, p.mean_m, atol=5e-4)
    np.testing.assert_allclose(back.cov_m2, p.cov_m2, atol=1e-7)
    assert len(wire) < 2_000  # 21 points, 30 times a second
    assert back.waiting is False and SharedPrediction.from_json(replace(p, waiting=True).to_json()).waiting
    older = json.loads(wire)
    del older["waiting"]  # optional: a sender that does not say is not waiting
    assert SharedPrediction.from_json(json.dumps(older)).waiting is False


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: d.update(version=2), "version 2"),
        (lambda d: d.update(vehicle=0), "MAVLink system id"),
        (lambda d: d.update(time_s=float("nan")), "time_s must be a finite number"),
        (lambda d: d.update(radius_m=9), "radius_m must be in"),
        (lambda d: d["times_s"].__setitem__(0, 0.1), "times_s must rise from 0"),
        (lambda d: d["mean_m"].pop(), "mean_m must have shape"),
        (lambda d: d["cov_m2"].__setitem__(0, [-1, 0, 0, 1, 0, 1]), "positive semi-definite"),
        (lambda d: d.update(mean_m="x"), "mean_m must"),
        (lambda d: d.update(waiting=1), "waiting must be true or false"),
    ],
)
def test_a_bad_shared_prediction_is_refused_with_its_reason(edit, expected):
    data = json.loads(_prediction().to_json())
    edit(data)
    with pytest.raises(ValueError, match=expected):
        SharedPrediction.from_json(json.dumps(data))
    with pytest.raises(ValueError, match="not JSON"):
        SharedPrediction.from_json(b"\xff{")


def test_a_neighbour_is_fresh_then_stale_then_a_growing_keep_out():
    config = NeighbourConfig()
    p = _prediction(velocity=(1.0, 0.0, 0.0))
    fresh = neighbour_obstacle(p, 10.0, 0.3, config)
    assert fresh.shape.radius == pytest.approx(0.55)
    np.testing.assert_allclose(fresh.at([11.0])[0], [[6.0, 5.0, 1.2]])
    stale = neighbour_obstacle(p, 10.5, 0.3, config)  # half a second late: the same mean, less sure
    np.testing.assert_allclose(stale.at([11.0])[0], fresh.at([11.0])[0])
    assert stale.at([11.0])[1][0, 0, 0] == pytest.approx(fresh.at([11.0])[1][0, 0, 0] + 0.25**2)
    silent = [neighbour_obstacle(p, 10.0 + age, 0.3, config) for age in (2.0, 3.0, 30.0)]
    for keep_out in silent:  # where it was last heard of, whenever asked
        np.testing.assert_allclose(keep_out.at([10.0, 50.0])[0], [[5.0, 5.0, 1.2]] * 2)
    assert [o.shape.radius for o in silent] == pytest.approx([2.55, 3.55, 3.55])


def test_keep_right_shifts_each_horizontal_heading_to_its_right():
    path = np.array([[1.0, 5.0, 0.0], [1.0, 5.0, 1.2], [9.0, 5.0, 1.2], [9.0, 9.0, 1.2]])
    lane = keep_right_lane(path, 0.6)
    np.testing.assert_allclose(lane[1:3, 1], [4.4, 4.4])  # east-bound: right is south
    np.testing.assert_allclose(lane[2:, 0], [9.6, 9.6])  # north-bound: right is east
    np.testing.assert_allclose(lane[0], path[0])  # a vertex of vertical segments only stays
    np.testing.assert_allclose(lane[:, 2], path[:, 2])


def test_right_of_way_goes_to_the_lower_id():
    """Vehicle 3 takes vehicle 2's prediction as less certain the further it predicts flying, and
    vehicle 1's as sent; a hovering vehicle's stays as sent for everybody."""
    config, flying, hovering = NeighbourConfig(), _prediction(2, velocity=(1.0, 0, 0)), _prediction(2)
    as_sent = neighbour_obstacle(flying, 10.0, 0.3, config)
    given_way = neighbour_obstacles(3, [flying], 10.0, 0.3, config)[0]
    assert neighbour_obstacles(1, [flying], 10.0, 0.3, config)[0].at([14.0])[1][0, 0, 0] == pytest.approx(
        as_sent.at([14.0])[1][0, 0, 0]
    )
    extra = given_way.at([14.0])[1][0, 0, 0] - as_sent.at([14.0])[1][0, 0, 0]
    assert extra == pytest.approx((config.give_way_growth * 4.0) ** 2)  # 4 m predicted: (0.2 x 4)^2
    still = neighbour_obstacles(3, [hovering], 10.0, 0.3, config)[0]
    np.testing.assert_allclose(
        still.at([14.0])[1], neighbour_obstacle(hovering, 10.0, 0.3, config).at([14.0])[1]
    )


def test_who_is_passed_and_who_backs_off():
    """A parked neighbour (still, not waiting) is gone by, not passed; one flying at this vehicle, or
    waiting for it, is passed (keep right); a waiting vehicle of lower id near ahead makes this one
    back off, one of higher id does not."""
    here, east = np.array([3.0, 5.0, 1.2]), np.array([1.0, 0.0])
    parked, coming = _prediction(2), _prediction(2, velocity=(-1.0, 0, 0))
    waiting = replace(parked, waiting=True)
    assert parked.still and not coming.still
    assert not encountered(here, east, [parked], 3.0)
    assert encountered(here, east, [coming], 3.0) and encountered(here, east, [waiting], 3.0)
    assert not encountered(here, -east, [coming], 3.0)  # behind
    assert gives_way(3, here, east, [waiting], 3.0) and not gives_way(1, here, east, [waiting], 3.0)
    assert not gives_way(3, here, east, [coming], 3.0)


def test_the_lane_narrows_through_a_window_and_stays_off_the_walls():
    """3-Window's path: the lane keeps its 0.6 m where the room is open and narrows (never below 0)
    where a shifted segment would run into a wall's frame; every lane point is out of the walls."""
    mission = parse_mission(example_mission("3-window"))[0]
    controller = LqgObstacleController(mission, PARAMS)
    lane = keep_right_path(controller.guide, controller.obstacles, 0.6)
    shift = np.array(
        [np.linalg.norm(p[:2] - controller.path_point(controller.progress_m(p))[:2]) for p in lane.vertices]
    )
    assert shift.max() == pytest.approx(0.6, abs=0.05) and shift[1:].min() < 0.3
    s, points = lane.sample(0.05)
    assert controller.obstacles.signed_distance(points).min() > 0.0


def test_each_vehicle_flies_the_physics_asked_for_from_its_own_start():
    """``lqgo batch FLEET --physics rotorpy --airframe hummingbird``: every vehicle on that backend
    and airframe, from its mission's start, with its own seed."""
    missions = fleet_missions("head-on-2")
    asked = PhysicsConfig(backend="rotorpy", airframe="hummingbird")
    second = vehicle_physics(missions[1], 2, 5, None, asked)
    assert (second.backend, second.airframe, second.seed) == ("rotorpy", "hummingbird", 1005)
    assert second.start_enu_m == pytest.approx(tuple(missions[1].start[:2]))


def test_vehicle_contacts_count_entries_and_the_closest_approach():
    contacts = VehicleContacts([0.25, 0.25, 0.3])
    far = np.array([[0.0, 0, 1], [2.0, 0, 1], [4.0, 0, 1]])
    assert contacts.check(0.0, far) == []
    touching = far.copy()
    touching[1, 0] = 0.4
    assert contacts.check(0.1, touching) == [(0, 1)] and contacts.check(0.2, touching) == []
    assert contacts.collisions == 1 and contacts.min_separation_m == pytest.approx(-0.1)
    assert contacts.events == [{"time_s": 0.1, "vehicles": [1, 2]}]


def test_fleets_are_named_and_validate():
    assert fleet_names() == ["head-on-2", "swap-4", "crossing-8", "windows-4"]
    assert is_fleet("crossing-16") and not is_fleet("crossing-99") and not is_fleet("3-window")
    missions = fleet_missions("crossing-8")
    assert [m.vehicle for m in missions] == list(range(1, 9))
    np.testing.assert_allclose(missions[0].goal[:2] + missions[4].goal[:2], [10.0, 10.0])  # antipodal
    with pytest.raises(KeyError, match="known: head-on-2"):
        fleet_missions("swap-5")


def _assert_all_arrive(result):
    assert result.goal_reached, [v.status for v in result.vehicles]
    assert result.collisions == 0 and result.inter_vehicle_collisions == 0
    assert result.min_separation_m > 0.0


def test_a_head_on_pair_does_not_deadlock():
    """Two vehicles nose to nose on one line: with the rules both arrive; without them (no lane to
    the right, no right of way) each waits for the other until the flight times out (the symmetric
    deadlock)."""
    missions = fleet_missions("head-on-2")
    _assert_all_arrive(fly_fleet_in_process(missions, seed=0))
    frozen = ControllerConfig(neighbours=NeighbourConfig(keep_right_m=0.0, give_way_growth=0.0))
    stuck = fly_fleet_in_process(
        missions, seed=0, controller_config=frozen, config=InProcessConfig(max_time_s=12.0)
    )
    assert not stuck.goal_reached and stuck.collisions == 0


def _sample(time_s: float) -> int:
    """The index of the 10 Hz trace sample at ``time_s`` after take-off."""
    return int(round(time_s / 0.1))


def test_a_neighbour_that_goes_silent_mid_flight_is_kept_out():
    """Vehicle 2 of a head-on pair stops sharing 2 s into the flight: vehicle 1 keeps its last
    prediction until it is silent_after_s old, then a growing keep-out sphere around where it was
    heard last, and backs away from it (the sphere grows faster than the planner's margin, so it
    is overtaken by the rim and stays nearer than that); vehicle 2, still hearing vehicle 1, goes
    round it and arrives."""
    missions = fleet_missions("head-on-2")
    result = fly_fleet_in_process(
        missions, seed=0, silences={2: 2.0}, config=InProcessConfig(max_time_s=25.0)
    )
    assert result.collisions == 0 and result.min_separation_m > 0.0
    assert result.vehicles[1].goal_reached
    trace_1, trace_2 = np.array(result.traces[0]), np.array(result.traces[1])
    heard_last = trace_2[_sample(2.0)]
    distance_m = np.linalg.norm(trace_1 - heard_last, axis=1)
    silent = _sample(2.0 + NeighbourConfig().silent_after_s)
    assert distance_m[_sample(5.0) :].min() > distance_m[silent]  # once the keep-out has grown: never nearer
    assert not result.vehicles[0].goal_reached  # the keep-out blocks its way: it waits
