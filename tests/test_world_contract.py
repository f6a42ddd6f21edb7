"""The map belongs to the vehicle (docs/safety.md): a mission may add obstacles to the vehicle's
world, never remove, move or shrink one, nor widen the lab or shrink the robot."""

from __future__ import annotations

import copy
import json

import pytest

from companion.cli import main
from companion.tools.harness import FlightHarness, HarnessConfig
from mission.examples import resolve_mission
from mission.schema import MissionError, load_world_file, validate_world
from mission.world import World, world_problems, world_sha256

MISSION, DATA = resolve_mission("3-window")
KNOWN = MISSION.world


def _world(edit) -> World:
    data = copy.deepcopy(DATA["world"])
    edit(data)
    world, problems = validate_world(data)
    assert world is not None, problems
    return world


def test_the_same_world_passes_and_is_named_by_its_geometry():
    renamed = _world(lambda w: w.update(name="lab 2"))
    assert world_problems(KNOWN, renamed) == [] and world_sha256(renamed) == world_sha256(KNOWN)
    assert world_sha256(_world(lambda w: w["obstacles"][0]["hi"].__setitem__(2, 0.36))) != world_sha256(KNOWN)


def test_a_mission_may_add_an_obstacle():
    extra = {"type": "sphere", "center": [6.0, 2.5, 1.0], "radius": 0.2}
    assert world_problems(KNOWN, _world(lambda w: w["obstacles"].append(extra))) == []


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda w: w.update(obstacles=[]), "known obstacle 0 "),  # and every other
        (lambda w: w["obstacles"][4]["hi"].__setitem__(2, 1.0), "known obstacle 4 "),  # shrunk
        (lambda w: w["obstacles"][4]["lo"].__setitem__(0, 4.0), "known obstacle 4 "),  # moved (and grown)
        (lambda w: w["bounds"]["hi"].__setitem__(0, 20.0), "reach outside the known lab"),
        (lambda w: w.update(robot_radius_m=0.1), "robot radius 0.1 m is smaller than the known 0.25 m"),
    ],
)
def test_a_mission_cannot_remove_shrink_or_move_a_known_obstacle(edit, expected):
    problems = world_problems(KNOWN, _world(edit))
    assert any(expected in p for p in problems), problems
    assert all(p.startswith("world: planned for unnamed (sha256 ") for p in problems)


def test_a_known_moving_obstacle_must_be_kept_as_it_moves():
    door = {
        "type": "box",
        "size": [0.3, 1.0, 3.0],
        "trajectory": [[0.0, 6.0, 1.0, 1.5], [5.0, 6.0, 4.0, 1.5]],
    }
    known = _world(lambda w: w["obstacles"].append(door))
    assert world_problems(known, known) == []
    assert any("known obstacle 12 " in p for p in world_problems(known, KNOWN))  # dropped
    faster = copy.deepcopy(door)
    faster["trajectory"][1][0] = 2.5
    assert any(
        "known obstacle 12 " in p
        for p in world_problems(known, _world(lambda w: w["obstacles"].append(faster)))
    )


def test_an_empty_map_lists_every_known_obstacle():
    problems = world_problems(KNOWN, _world(lambda w: w.update(obstacles=[])))
    assert len(problems) == len(KNOWN.obstacles) == 12


def test_world_files_are_read_from_a_world_or_a_mission_and_checked(tmp_path):
    world_only = tmp_path / "lab.json"
    world_only.write_text(json.dumps({**DATA["world"], "name": "3-window lab"}))
    mission_file = tmp_path / "mission.json"
    mission_file.write_text(json.dumps(DATA))
    assert world_sha256(load_world_file(world_only)) == world_sha256(load_world_file(mission_file))
    assert load_world_file(world_only).name == "3-window lab"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**DATA["world"], "robot_radius_m": -1}))
    with pytest.raises(MissionError, match=r"world .*bad\.json: 1 problem") as caught:
        load_world_file(bad)
    assert caught.value.problems == ["world.robot_radius_m: -1 is out of range (expected in [0, 5] m)"]
    with pytest.raises(MissionError, match="cannot read the file"):
        load_world_file(tmp_path / "nope.json")


def test_the_companion_will_not_start_without_a_map(capsys):
    assert main(["companion", "--vehicle-port", "9"]) == 2
    err = capsys.readouterr().err
    assert "no obstacle map: give the vehicle's world with --world FILE" in err and "Traceback" not in err


def test_the_companion_with_a_bad_map_says_what_is_wrong(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["companion", "--vehicle-port", "9", "--world", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("companion: cannot start: world ") and "not valid JSON" in err


@pytest.mark.slow
def test_a_valid_mission_with_an_empty_map_is_rejected_by_the_vehicle_and_the_right_one_flies(tmp_path):
    """The finding: ``"obstacles": []`` and a straight path validate, and used to fly the vehicle
    through every wall. The daemon (``--world`` from the harness, the simulator's map) rejects it
    with the reason, and the real mission is still accepted and flown."""
    straight = {**DATA, "path": [DATA["path"][0], DATA["path"][1], [0.8, 2.5, 0.9]]}
    straight["world"] = {**DATA["world"], "obstacles": []}
    with FlightHarness(MISSION, DATA, HarnessConfig(out_dir=tmp_path, quiet=True)) as h:
        reply = h.upload(straight)
        assert not reply["accepted"] and len(reply["problems"]) == 12, reply
        assert "known obstacle 0 " in reply["problems"][0] and "sha256" in reply["problems"][0]
        assert h.upload(h.data)["accepted"]
        assert h.wait_for_goal(timeout_s=60)
    summary = h.summary({"accepted": True})
    assert summary["goal_reached"] and summary["collisions"] == 0, summary
