"""The mission schema: every problem listed by JSON path, limits, exact segment tests, never a raise."""

import copy
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.geometry import Box, Sphere
from mission.examples import example_mission
from mission.schema import (
    MAX_LISTED_PROBLEMS,
    MAX_OBSTACLES,
    MAX_PAYLOAD_BYTES,
    MAX_WAYPOINTS,
    Mission,
    MissionError,
    load_mission,
    parse_mission,
    segments_hit,
    validate_world,
)


@pytest.fixture
def good() -> dict:
    return example_mission("3-window")


def problems_of(data) -> list[str]:
    mission, problems = parse_mission(data)
    assert mission is None and problems
    return problems


def test_valid_mission_round_trips(good):
    mission, problems = parse_mission(json.dumps(good).encode())
    assert problems == [] and isinstance(mission, Mission)
    assert mission.to_dict() == parse_mission(mission.to_dict())[0].to_dict()
    np.testing.assert_array_equal(mission.goal, good["path"][-1])
    assert mission.path.shape == (len(good["path"]), 3) and not mission.path.flags.writeable
    assert mission.mission_id == parse_mission(good)[0].mission_id


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda m: m["path"][3].__setitem__(2, math.nan), "path[3]: z is NaN"),
        (lambda m: m["path"][3].__setitem__(0, "east"), "path[3]: x is the string 'east', not a number"),
        (lambda m: m["path"].__setitem__(2, [1.0, 2.0]), "path[2]: expected [x, y, z] (3 numbers), got 2"),
        (lambda m: m["world"]["obstacles"][2]["lo"].__setitem__(0, 9.0), "world.obstacles[2]: lo > hi"),
        (
            lambda m: m["world"]["obstacles"][0].update(type="cone"),
            'world.obstacles[0].type: expected "box" or "sphere"',
        ),
        (
            lambda m: m["world"]["obstacles"][0].update(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]),
            "world.obstacles[0]: Box.rotation must be a proper rotation",
        ),
        (
            lambda m: m["world"]["bounds"].update(hi=[10, 5, -1]),
            "world.bounds: lo [0.0, 0.0, 0.0] must be below hi",
        ),
        (
            lambda m: m["path"].insert(1, [7.5, 2.5, 1.0]),
            "path[1]: (7.50, 2.50, 1.00) is inside world.obstacles[3]",
        ),
        (lambda m: m["path"].insert(1, [1.0, 2.5, 1.0]), "path[0]-path[1]: passes through world.obstacles["),
        (
            lambda m: m["path"].insert(1, [11.0, 2.5, 1.0]),
            "path[1]: (11.00, 2.50, 1.00) is outside the lab bounds [0, 10] x [0, 5] x [0, 3]",
        ),
        (lambda m: m["path"].insert(2, [9.2, 2.5, 2.9]), "path[2]: 0.10 m from the lab boundary z = 3"),
        (lambda m: m["path"].insert(2, list(m["path"][1])), "path[2]: repeats path[1]"),
        (lambda m: m.update(path=[[9.2, 2.5, 0.0]]), "path: needs at least 2 waypoints"),
        (lambda m: m.update(p_bar=0.0), "p_bar: 0 is out of range (expected in [1e-06, 1])"),
        (
            lambda m: m.update(p_bar=True),
            "p_bar: is a boolean, not a number (expected a number in [1e-06, 1])",
        ),
        (
            lambda m: m.update(goal_tolerance_m=-1),
            "goal_tolerance_m: -1 is out of range (expected in (0, 10] m)",
        ),
        (lambda m: m.update(noise_scale=10**400), "noise_scale: is too large"),
        (lambda m: m.pop("noise_scale"), "noise_scale: missing"),
        (lambda m: m.update(noise_scale=1e6), "noise_scale: 1e+06 is out of range (expected in [0, 10])"),
        (lambda m: m.update(p_bar=1e-300), "p_bar: 1e-300 is out of range (expected in [1e-06, 1])"),
        (lambda m: m["world"].update(robot_radius_m=50), "world.robot_radius_m: 50 is out of range"),
        (
            lambda m: m["world"]["bounds"]["hi"].__setitem__(0, 1e9),
            "world.bounds: (1000000000.00, 5.00, 3.00) is beyond the limit of 1000 m from the origin",
        ),
        (
            lambda m: m["world"]["obstacles"].append({"type": "sphere", "center": [1e7, 0, 0], "radius": 1}),
            "world.obstacles[12].center: (10000000.00, 0.00, 0.00) is beyond the limit of 1000 m",
        ),
        (
            lambda m: m.update(take_over_airborne="yes"),
            "take_over_airborne: expected true or false, got the string 'yes'",
        ),
        (lambda m: m.update(vehicle=0), "vehicle: expected a MAVLink system id"),
        (lambda m: m.update(name=7), "name: expected a string"),
        (lambda m: m.update(colour="red"), "colour: unknown field"),
        (lambda m: m["world"].update(robot_radius_m=math.inf), "world.robot_radius_m: is infinite"),
        (lambda m: m.pop("world"), "world: missing"),
        (lambda m: m.update(version=2), "version: unknown version 2 (this lqgo reads version 1)"),
        (lambda m: m.pop("version"), "version: missing"),
        (
            lambda m: m["world"]["obstacles"].append(
                {"type": "sphere", "radius": 0.3, "trajectory": [[0, 1, 2]]}
            ),
            "world.obstacles[12].trajectory[0]: expected [t, x, y, z], got a list of 3",
        ),
        (
            lambda m: m["world"]["obstacles"].append(
                {"type": "sphere", "radius": 0.3, "trajectory": [[2, 1, 2, 1], [1, 1, 3, 1]]}
            ),
            "world.obstacles[12].trajectory: knot times must increase, got [2.0, 1.0]",
        ),
        (
            lambda m: m["world"]["obstacles"].append(
                {"type": "sphere", "center": [1, 1, 1], "radius": 0.3, "trajectory": [[0, 1, 2, 1]]}
            ),
            "world.obstacles[12].center: unknown field (expected one of type, radius, trajectory,",
        ),
        (
            lambda m: m["world"]["obstacles"].append(
                {"type": "box", "size": [1, 0, 1], "trajectory": [[0, 1, 2, 1]]}
            ),
            "world.obstacles[12].size: every side must be in (0, 2000] m",
        ),
        (
            lambda m: m["world"]["obstacles"].append(
                {"type": "box", "size": [1, 1, 1], "trajectory": [[0, 1, 2, 1]], "position_std_m": -0.1}
            ),
            "world.obstacles[12].position_std_m: -0.1 is out of range (expected in [0, 10] m)",
        ),
        (
            lambda m: m["world"]["obstacles"].append(
                {"type": "sphere", "radius": 1, "trajectory": [[-1, 1, 2, 1]]}
            ),
            "world.obstacles[12].trajectory: knot times must be in [0, 1e+06] s of vehicle time",
        ),
    ],
)
def test_each_problem_is_named_by_path(good, edit, expected):
    edit(good)
    problems = problems_of(good)
    assert any(p.startswith(expected) for p in problems), problems


def test_every_problem_is_listed_at_once(good):
    good["path"][3][2] = math.nan
    good["path"][5][0] = math.inf
    good["world"]["obstacles"][2]["lo"][0] = 9.0
    good["p_bar"] = 2
    problems = problems_of(good)
    assert problems[0].startswith("p_bar:")
    where = {p.split(":")[0] for p in problems}
    assert where >= {"p_bar", "world.obstacles[2]", "path[3]", "path[5]", "path"}
    assert "path: not checked against the lab bounds and obstacles until the world is valid" in problems


def test_the_start_may_sit_on_the_floor_but_no_other_waypoint(good):
    assert good["path"][0][2] == 0.0 and parse_mission(good)[0] is not None
    good["path"].append([0.8, 2.5, 0.0])
    assert problems_of(good) == [
        "path[9]: 0.00 m from the lab boundary z = 0, closer than the robot radius 0.25 m"
    ]


@pytest.mark.parametrize(
    "data, expected",
    [
        (b"\xff\xfe{}", "mission: not UTF-8 text (bad byte at offset 0)"),
        (
            '{"version": 1,',
            "mission: not valid JSON: Expecting property name enclosed in double quotes at line 1 column 15",
        ),
        ("[1, 2]", "mission: expected a JSON object, got a list of 2"),
        ("", "mission: empty (expected a JSON object)"),
        ("[" * 100_000, "mission: not valid JSON"),
        ("1" * 5000, "mission: not valid JSON"),
        (
            b" " * (MAX_PAYLOAD_BYTES + 1),
            f"mission: {MAX_PAYLOAD_BYTES + 1} bytes is larger than the limit of {MAX_PAYLOAD_BYTES} bytes",
        ),
        (42, "mission: expected JSON text or an object, got int"),
    ],
)
def test_bad_payloads(data, expected):
    assert problems_of(data)[0].startswith(expected)


def test_size_limits_are_stated(good):
    many = copy.deepcopy(good)
    many["path"] = [[5.0, 2.5, 1.0]] * (MAX_WAYPOINTS + 1)
    assert problems_of(many) == [
        f"path: {MAX_WAYPOINTS + 1} waypoints is more than the limit of {MAX_WAYPOINTS}"
    ]
    good["world"]["obstacles"] = good["world"]["obstacles"] * 30
    assert f"more than the limit of {MAX_OBSTACLES}" in problems_of(good)[0]


def test_a_flood_of_problems_is_summarized(good):
    good["path"] = [[math.nan, math.nan, math.nan]] * 100
    problems = problems_of(good)
    assert len(problems) == 51 and problems[-1] == "... and 250 more problem(s)"


def test_planar_mission_needs_planar_points():
    mission = example_mission("l-corridor")
    assert parse_mission(mission)[0].dim == 2
    mission["path"][1] = [4.9, 1.1, 0.5]
    assert problems_of(mission) == ["path[1]: expected [x, y] (2 numbers), got 3"]


def test_load_mission_raises_with_problems(tmp_path, good):
    good["p_bar"] = "high"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(good))
    expected = r"bad.json: 1 problem\(s\):\n  - p_bar: is the string 'high', not a number"
    with pytest.raises(MissionError, match=expected) as info:
        load_mission(bad)
    assert info.value.problems == [
        "p_bar: is the string 'high', not a number (expected a number in [1e-06, 1])"
    ]
    with pytest.raises(MissionError, match="cannot read the file"):
        load_mission(tmp_path / "missing.json")


def test_validate_world_reports_a_world_file():
    sphere = {"type": "sphere", "center": [0.5, 0.5, 0.5], "radius": 1}
    world, problems = validate_world(
        {"bounds": {"lo": [0, 0], "hi": [1, 1]}, "robot_radius_m": 0.1, "obstacles": [sphere]}
    )
    assert world is None and problems == ["world.obstacles[0].center: expected [x, y] (2 numbers), got 3"]


def test_segments_hit_is_exact():
    box = Box([0, 0, 0], [1, 1, 1])
    a = np.array(
        [[-1, 0.5, 0.5], [-1, 1.0, 0.5], [-1, 1.001, 0.5], [0.5, 0.5, 0.5], [-1, -1, 0.5], [2, 0.5, 0.5]]
    )
    b = np.array(
        [[2, 0.5, 0.5], [2, 1.0, 0.5], [2, 1.001, 0.5], [0.6, 0.5, 0.5], [0.01, 0.01, 0.5], [3, 0.5, 0.5]]
    )
    # through; along a face (touching only); just outside; fully inside; a corner cut; beyond the box
    np.testing.assert_array_equal(segments_hit(box, a, b), [True, False, False, True, True, False])
    turn = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    rotated = Box([0, 0], [2, 0.2], turn)
    seg = np.array([[1.0, -1.0]]), np.array([[1.0, 1.0]])
    assert segments_hit(rotated, *seg)[0]
    pts = np.linspace(seg[0][0], seg[1][0], 2001)
    assert rotated.contains(pts).any()
    ball = Sphere([0, 0, 0], 1.0)
    inside_and_tangent = np.array([[-2, 0.99, 0], [-2, 1.0, 0]]), np.array([[2, 0.99, 0], [2, 1.0, 0]])
    np.testing.assert_array_equal(segments_hit(ball, *inside_and_tangent), [True, False])


@pytest.mark.slow
def test_segments_hit_agrees_with_fine_sampling():
    rng = np.random.default_rng(3)
    turn = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    turn *= np.sign(np.linalg.det(turn))
    for obstacle in (Box([0, 0, 0], [1, 2, 0.5], turn), Sphere([0.5, 0.5, 0.5], 0.7)):
        a, b = rng.uniform(-2, 3, (300, 3)), rng.uniform(-2, 3, (300, 3))
        t = np.linspace(0, 1, 4001)[:, None, None]
        sampled = obstacle.contains((a + t * (b - a)).reshape(-1, 3)).reshape(len(t), -1).any(axis=0)
        exact = segments_hit(obstacle, a, b)
        assert np.mean(exact == sampled) > 0.99 and not np.any(sampled & ~exact)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5)
    ),
    max_leaves=30,
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(json_values)
def test_fuzz_any_json_value_never_raises(value):
    mission, problems = parse_mission(json.dumps(value))
    assert mission is None and problems and all(isinstance(p, str) for p in problems)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_fuzz_any_bytes_never_raise(data):
    mission, problems = parse_mission(data)  # 200 random bytes are never a valid mission
    assert mission is None and problems and all(isinstance(p, str) for p in problems)


def _nodes(value, trail=()):
    """Every (container, key) pair of a JSON value, depth first."""
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, child in items:
        yield trail + (key,)
        yield from _nodes(child, trail + (key,))


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fuzz_a_mutated_mission_never_raises(good, data):
    """Replace one random node of a valid mission with random JSON: a verdict, never an exception."""
    mission = copy.deepcopy(good)
    *parents, key = data.draw(st.sampled_from(list(_nodes(mission))))
    node = mission
    for k in parents:
        node = node[k]
    node[key] = data.draw(json_values)
    for payload in (mission, json.dumps(mission)):
        result, problems = parse_mission(payload)  # no catch-all: a validator bug raises here
        if result is None:
            assert 0 < len(problems) <= MAX_LISTED_PROBLEMS + 1
            assert all(isinstance(p, str) and ": " in p and "\n" not in p for p in problems), problems
        else:  # a mutation that leaves a valid mission: it is that mission, and says so again
            assert problems == []
            assert parse_mission(result.to_dict())[0].mission_id == result.mission_id


def test_a_moving_obstacle_round_trips_and_may_cross_the_path(good):
    """A moving obstacle's trajectory may cross the guiding path (the companion waits for it); the
    world keeps it apart from the still ones and writes it back as it came."""
    crossing = {
        "type": "sphere",
        "radius": 0.3,
        "position_std_m": 0.05,
        "trajectory": [[0.0, 8.0, 0.5, 0.9], [10.0, 8.0, 4.5, 0.9]],
    }
    good["world"]["obstacles"].append(crossing)
    mission, problems = parse_mission(good)
    assert problems == [] and len(mission.world.moving) == 1 and len(mission.world.obstacles) == 12
    assert mission.to_dict()["world"]["obstacles"][-1] == crossing
    np.testing.assert_allclose(mission.world.moving[0].at([5.0])[0], [[8.0, 2.5, 0.9]])


def test_an_unknown_key_with_control_characters_is_named_escaped():
    """A key is the sender's text: a newline or an escape sequence in it reaches the problem list
    (and every log that prints it) escaped, on one line (found by the mutation fuzz above)."""
    data = copy.deepcopy(example_mission("3-window"))
    data["world"]["\n\x1b[2J"] = 1
    mission, problems = parse_mission(data)
    assert mission is None
    assert problems[0].startswith("world.\\n\\x1b[2J: unknown field"), problems
    assert all("\n" not in p and "\x1b" not in p for p in problems)
