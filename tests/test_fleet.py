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
    Neighbours,
    SharedPrediction,
    cruise_start_m,
    flat_headings,
    keep_right_lane,
    keep_right_path,
)
from companion.lqg import GuidingPath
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


def _avoided(vehicle, predictions, now_s, config=NeighbourConfig()):
    """Each of ``predictions`` as vehicle ``vehicle`` avoids it at ``now_s``: (radius, mean, cov) at
    the times asked for, one sphere per prediction."""
    (spheres,) = Neighbours.of(predictions).obstacles(vehicle, now_s, 0.3, config)
    return lambda times: (spheres.radius_m, *spheres.at(times))


def test_a_neighbour_is_fresh_then_stale_then_a_growing_keep_out():
    p = _prediction(velocity=(1.0, 0.0, 0.0))
    radius, mean, cov = _avoided(1, [p], 10.0)([11.0])
    assert radius[0] == pytest.approx(0.55)  # both radii
    np.testing.assert_allclose(mean[0], [[6.0, 5.0, 1.2]])
    _, stale_mean, stale_cov = _avoided(1, [p], 10.5)([11.0])  # half a second late: less sure
    np.testing.assert_allclose(stale_mean, mean)
    assert stale_cov[0, 0, 0, 0] == pytest.approx(cov[0, 0, 0, 0] + 0.25**2)
    for age, keep_out_m in ((2.0, 2.55), (3.0, 3.55), (30.0, 3.55)):  # where it was last heard of
        radius, mean, _ = _avoided(1, [p], 10.0 + age)([10.0, 50.0])
        assert radius[0] == pytest.approx(keep_out_m)
        np.testing.assert_allclose(mean[0], [[5.0, 5.0, 1.2]] * 2)


def test_neighbours_of_different_knots_and_silences_are_all_avoided():
    """A fleet of mixed senders (another horizon, one silent): every one is a sphere, in its stack."""
    short = replace(_prediction(3), times_s=np.arange(0.0, 2.01, 0.2))
    short = replace(short, mean_m=short.mean_m[:11], cov_m2=short.cov_m2[:11])
    silent = _prediction(4, time_s=5.0, position=(1.0, 1.0, 1.2))
    stacks = Neighbours.of([_prediction(2), short, silent]).obstacles(1, 10.0, 0.3, NeighbourConfig())
    assert sorted(len(s.times_s[0]) for s in stacks) == [1, 11, 21]
    assert sum(len(s) for s in stacks) == 3


def test_ahead_means_the_cruise_heading_from_take_off_on_and_back_off_stops_at_its_top():
    """On a take-off (vertical) segment "ahead" is the first cruise heading: a climbing vehicle
    already sees who is in its way; backing off goes no lower than the top of the climb."""
    path = GuidingPath.of([[1.0, 5.0, 0.0], [1.0, 5.0, 1.2], [9.0, 5.0, 1.2], [9.0, 9.0, 1.2]], 3)
    np.testing.assert_allclose(flat_headings(path), [[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert cruise_start_m(path) == pytest.approx(1.2)
    assert not flat_headings(GuidingPath.of([[1.0, 5.0, 0.0], [1.0, 5.0, 1.2]], 3)).any()


def test_with_no_safe_target_a_vehicle_gets_away_from_the_nearest():
    here = np.array([3.0, 5.0, 1.2])
    near = Neighbours.of([_prediction(2, position=(3.6, 5.0, 1.2)), _prediction(3, position=(3.0, 3.0, 1.2))])
    np.testing.assert_allclose(near.away(here, 0.4), [-1.0, 0.0])  # only the one within 0.4 m of touching
    both = near.away(here, 2.0)  # both: mostly from the nearer
    assert both[0] < -0.9 and both[1] > 0
    assert near.away(here, 0.2) is None


def test_keep_right_shifts_each_horizontal_heading_to_its_right():
    path = np.array([[1.0, 5.0, 0.0], [1.0, 5.0, 1.2], [9.0, 5.0, 1.2], [9.0, 9.0, 1.2]])
    lane = keep_right_lane(path, 0.6)
    np.testing.assert_allclose(lane[1:3, 1], [4.4, 4.4])  # east-bound: right is south
    np.testing.assert_allclose(lane[2:, 0], [9.6, 9.6])  # north-bound: right is east
    np.testing.assert_allclose(lane[0], path[0])  # a vertex of vertical segments only stays
    np.testing.assert_allclose(lane[:, 2], path[:, 2])


def test_right_of_way_goes_to_the_lower_id():
    """Vehicle 3 takes vehicle 2's prediction as less certain the further it predicts flying, and
    vehicle 1 takes it as sent; a hovering vehicle's stays as sent for everybody."""
    config, flying, hovering = NeighbourConfig(), _prediction(2, velocity=(1.0, 0, 0)), _prediction(2)
    as_sent = _avoided(1, [flying], 10.0)([14.0])[2][0, 0, 0, 0]
    assert as_sent == pytest.approx(flying.cov_m2[-1, 0, 0])
    extra = _avoided(3, [flying], 10.0)([14.0])[2][0, 0, 0, 0] - as_sent
    assert extra == pytest.approx((config.give_way_growth * 4.0) ** 2)  # 4 m predicted: (0.2 x 4)^2
    np.testing.assert_allclose(
        _avoided(3, [hovering], 10.0)([14.0])[2], _avoided(1, [hovering], 10.0)([14.0])[2]
    )


def test_who_is_passed_and_who_backs_off():
    """A parked neighbour (still, not waiting) is gone by, not passed; one flying at this vehicle, or
    waiting for it, is passed (keep right); a waiting vehicle of lower id near ahead makes this one
    back off, one of higher id does not, and, once backed off for, it is until it has passed."""
    here, east = np.array([3.0, 5.0, 1.2]), np.array([1.0, 0.0])
    parked, coming = _prediction(2), _prediction(2, velocity=(-1.0, 0, 0))
    waiting = Neighbours.of([replace(parked, waiting=True)])
    assert parked.still and not coming.still
    assert not Neighbours.of([parked]).encountered(here, east, 3.0)
    assert Neighbours.of([coming]).encountered(here, east, 3.0) and waiting.encountered(here, east, 3.0)
    assert not Neighbours.of([coming]).encountered(here, -east, 3.0)  # behind
    config = NeighbourConfig()
    assert waiting.yielding_to(3, here, east, 10.0, config) == {2}
    assert not waiting.yielding_to(1, here, east, 10.0, config)
    assert not waiting.yielding_to(3, here, east, 12.0, config)  # silent: its "waiting" is stale
    coming_on = Neighbours.of([coming])
    assert not coming_on.yielding_to(3, here, east, 10.0, config)  # flying at it: passed, not backed off for
    assert coming_on.yielding_to(3, here, east, 10.0, config, held=frozenset({2})) == {2}  # until it passes
    assert not coming_on.yielding_to(3, here, -east, 10.0, config, held=frozenset({2}))
    assert not Neighbours.of([]).encountered(here, east, 3.0)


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


def test_with_no_safe_target_and_a_vehicle_touching_close_the_controller_backs_away():
    """Vehicle 1 of head-on-2 at 4 m along its line, a hovering vehicle 0.5 m ahead of it (inside
    both spheres and the margin: no target is safe): the target is up to 0.5 m straight back, away
    from it, not the last safe target or a hold where it is; at its goal it holds, parked."""
    mission = fleet_missions("head-on-2")[0]
    controller = LqgObstacleController(mission, PARAMS)
    P = np.diag(np.r_[np.full(6, 1e-4), np.full(7, 1e-6)])
    here = quad.hover_state(np.array([4.0, 5.0, 1.2]), 0.0, PARAMS)
    ahead = _prediction(2, time_s=0.0, position=(4.5, 5.0, 1.2))
    step = controller.step(here, P, 0.0, [ahead])
    assert step.holding and step.target[0] == pytest.approx(3.5, abs=0.05)
    np.testing.assert_allclose(step.target[1:], [5.0, 1.2], atol=0.05)
    at_goal = quad.hover_state(mission.goal.astype(float), 0.0, PARAMS)
    parked = controller.step(at_goal, P, 0.1, [replace(ahead, time_s=0.1, mean_m=ahead.mean_m + [4.0, 0, 0])])
    assert parked.holding and np.linalg.norm(parked.target - mission.goal) < 0.05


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


@pytest.mark.parametrize("name", fleet_names())
def test_no_path_passes_near_another_vehicles_goal(name):
    """A vehicle parked at its goal does not move aside: a path that passes it within two spheres
    and a margin is a deadlock the rules cannot break (windows-4's first east ends were one).
    Horizontally, at least 0.9 m, but where the path itself starts (another's goal in a swap)."""
    missions = fleet_missions(name)
    for mission in missions:
        flat = GuidingPath.of(np.asarray(mission.path)[:, :2], 2)
        for other in missions:
            goal = np.asarray(other.goal[:2])
            if other is not mission and np.linalg.norm(goal - mission.path[0][:2]) > 1e-6:
                gap_m = np.linalg.norm(flat.point_at(flat.project(goal)) - goal)
                assert gap_m > 0.9, (mission.vehicle, other.vehicle, gap_m)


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
    """The index of the 10 Hz trace sample at vehicle time ``time_s``."""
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
    config = NeighbourConfig()
    silent = _sample(2.0 + config.silent_after_s)
    nearest = silent + int(distance_m[silent : _sample(6.0)].argmin())
    assert distance_m[nearest : nearest + _sample(2.0)].max() > distance_m[nearest] + 0.5  # it backs away
    grown = _sample(2.0 + config.silent_after_s + config.keep_out_max_m / config.keep_out_growth_mps + 1.0)
    assert distance_m[grown:].min() > config.keep_out_max_m  # the keep-out at its full size: never inside
    assert not result.vehicles[0].goal_reached  # the keep-out blocks its way: it waits
