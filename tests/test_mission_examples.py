"""The shipped missions validate, are flyable (clearance) and have the paper's layouts."""

import numpy as np
import pytest

from companion.geometry import ObstacleUnion
from mission.examples import example_mission, example_names, load_example
from mission.schema import Mission

CLEARANCE_M = 0.25  # from the grown obstacles: a few cm of uncertainty at p_bar = 0.03 leaves margin


def sample_path(mission: Mission, step: float = 0.01) -> list[np.ndarray]:
    """Points every ``step`` m along each segment, one array per segment."""
    out = []
    for a, b in zip(mission.path[:-1], mission.path[1:]):
        n = max(int(np.linalg.norm(b - a) / step), 1) + 1
        out.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    return out


def test_names():
    assert example_names() == ["3-window", "s-maze", "l-corridor", "crossing-traffic", "open-field"]
    with pytest.raises(KeyError, match="known: 3-window, s-maze, l-corridor, crossing-traffic, open-field"):
        example_mission("4-window")


@pytest.mark.parametrize("name", example_names())
def test_shipped_mission_validates_and_keeps_clear(name):
    mission = load_example(name)
    assert mission.name == name and mission.version == 1 and mission.vehicle == 1
    grown = ObstacleUnion.of(mission.world.configuration_obstacles())
    lo, hi, r = mission.world.bounds_lo, mission.world.bounds_hi, mission.world.robot_radius_m
    for k, points in enumerate(sample_path(mission)):
        assert grown.signed_distance(points).min() >= CLEARANCE_M - 1e-9, f"segment {k}"
        to_walls = np.minimum(points - lo, hi - points)
        if mission.dim == 3 and k == 0:
            to_walls = to_walls[:, :2]  # the take-off leaves the floor
        assert to_walls.min() >= r, f"segment {k} is within the robot radius of the lab boundary"


@pytest.mark.parametrize("name", ["3-window", "s-maze"])
def test_quadrotor_missions_plan_as_the_paper(name):
    mission = load_example(name)
    assert mission.dim == 3 and mission.world.robot_radius_m == 0.25
    assert (mission.p_bar, mission.noise_scale, mission.goal_tolerance_m) == (0.03, 1.0, 0.3)
    np.testing.assert_array_equal(mission.world.bounds_lo, [0, 0, 0])
    np.testing.assert_array_equal(mission.world.bounds_hi, [10, 5, 3])
    assert mission.start[2] == 0.0 and mission.goal[2] >= 1.0  # from landed to hovering


def test_three_window_goes_east_to_west_through_three_windows():
    mission = load_example("3-window")
    assert mission.start[0] > 9 and mission.goal[0] < 1
    np.testing.assert_array_equal(mission.path[1] - mission.path[0], [0, 0, 0.9])  # straight up
    grown = ObstacleUnion.of(mission.world.configuration_obstacles())
    centres = []
    for x in (7.5, 5.0, 2.5):
        k = next(i for i, (a, b) in enumerate(zip(mission.path[:-1], mission.path[1:])) if a[0] > x > b[0])
        a, b = mission.path[k], mission.path[k + 1]
        assert np.allclose(a[1:], b[1:]) and a[0] - x == pytest.approx(0.6) and x - b[0] == pytest.approx(0.6)
        centres.append(a[1:])
        # a solid wall across the room: off the window, every (y, z) is blocked in the grown world
        y, z = np.meshgrid(np.linspace(0.1, 4.9, 49), np.linspace(0.1, 2.9, 29))
        wall = np.column_stack([np.full(y.size, x), y.ravel(), z.ravel()])
        off_window = np.max(np.abs(wall[:, 1:] - a[1:]), axis=1) > 0.55
        assert grown.contains(wall[off_window]).all()
    assert len({tuple(c) for c in centres}) == 3 and len({c[1] for c in centres}) == 3  # different heights


def test_s_maze_corridor():
    mission = load_example("s-maze")
    assert mission.start[0] > 8 and mission.start[1] < 1  # south-east, on the floor
    assert mission.goal[0] < 2 and mission.goal[1] > 4 and mission.goal[2] == 1.5  # north-west, in the air
    assert len(mission.path) == 5  # four straight lines
    grown = ObstacleUnion.of(mission.world.configuration_obstacles())
    corridor_half_width = 1.4 / 2 - mission.world.robot_radius_m
    for points in sample_path(mission)[1:]:  # after the take-off, along the corridor's centre line
        assert grown.signed_distance(points).min() >= corridor_half_width
    # the direct line from start to goal is blocked: the S must be flown
    direct = mission.start + np.linspace(0, 1, 500)[:, None] * (mission.goal - mission.start)
    assert grown.contains(direct).any()


def test_l_corridor_is_planar():
    mission = load_example("l-corridor")
    assert mission.dim == 2 and mission.world.robot_radius_m == 0.3 and mission.p_bar == 0.01
    assert len(mission.path) == 3


@pytest.mark.slow
def test_crossing_traffic_crosses_the_path_and_spares_its_ends():
    """Each moving obstacle (grown by the robot radius) blocks the guiding path now and then, and
    never reaches the start or the goal."""
    mission = load_example("crossing-traffic")
    assert len(mission.world.moving) == 3 and not mission.world.obstacles
    times = np.arange(0.0, 120.0, 0.05)
    points = np.concatenate(sample_path(mission))
    for j, moving in enumerate(mission.world.configuration_moving()):
        centres, _ = moving.at(times)
        blocked = [moving.shape.contains(points - c).any() for c in centres]
        assert 0.1 < np.mean(blocked) < 0.6, f"moving obstacle {j}"
        for end in (mission.start, mission.goal):
            assert not moving.shape.contains(end[None] - centres).any(), f"moving obstacle {j}"
