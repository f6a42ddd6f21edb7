"""Fleet scenarios: several vehicles in one world, each with its own mission (vehicle k is MAVLink
system k and flies mission k; docs/missions.md, "Fleets").

* ``head-on-2``: two vehicles on one line, each flying to the other's start.
* ``swap-4``: four vehicles swap the corners of a 10 m x 10 m room along its diagonals.
* ``crossing-N`` (``crossing-8``, ``crossing-16``, any N from 2 to 32): N vehicles on a circle of
  radius 4 m fly to the antipodal point, all through the centre.
* ``windows-4``: 3-Window's walls, two vehicles from each side through the same three windows.

Every mission validates like a user's (:func:`mission.schema.parse_mission`): paths clear of the
walls, inside the lab. They start landed, take off straight up and fly at the same height, and
share ``p_bar``, the noise scale and the goal tolerance of the paper's missions.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from mission.examples import example_mission
from mission.schema import Mission, MissionError, parse_mission

FLEETS: dict[str, str] = {
    "head-on-2": "two vehicles on one line fly to each other's start",
    "swap-4": "four vehicles swap the corners of a room along its diagonals",
    "crossing-8": "eight vehicles on a circle fly to the antipodal point (crossing-N: N of them)",
    "windows-4": "two vehicles from each side through 3-Window's walls",
}
CRUISE_M = 1.2  # the fleets' flying height (m)
ROOM = {"bounds": {"lo": [0.0, 0.0, 0.0], "hi": [10.0, 10.0, 3.0]}, "robot_radius_m": 0.25, "obstacles": []}
MAX_CROSSING = 32
EAST_ROW_X_M = 8.3  # windows-4: x of the rows the east ends are reached along (m)


def fleet_names() -> list[str]:
    return list(FLEETS)


def is_fleet(name: str) -> bool:
    return name in FLEETS or _crossing_count(name) is not None


def fleet_missions(name: str) -> list[Mission]:
    """The missions of fleet ``name``, vehicle 1 first; KeyError naming the known fleets."""
    missions = []
    for k, data in enumerate(_fleet_data(name), start=1):
        mission, problems = parse_mission({**data, "vehicle": k, "name": name})
        if mission is None:
            raise MissionError(problems, f"fleet {name}, vehicle {k}")
        missions.append(mission)
    return missions


def _fleet_data(name: str) -> list[dict[str, Any]]:
    count = _crossing_count(name)
    if count is not None:
        return _crossing(count)
    if name == "head-on-2":
        ends = [(1.0, 5.0), (9.0, 5.0)]
        return [_flight(ROOM, [a, b]) for a, b in (ends, ends[::-1])]
    if name == "swap-4":
        corners = [(2.0, 2.0), (8.0, 2.0), (8.0, 8.0), (2.0, 8.0)]
        return [_flight(ROOM, [c, corners[(k + 2) % 4]]) for k, c in enumerate(corners)]
    if name == "windows-4":
        return _windows()
    known = ", ".join([*FLEETS, "crossing-N"])
    raise KeyError(f"no fleet {name!r}; known: {known}")


def _crossing_count(name: str) -> int | None:
    match = re.fullmatch(r"crossing-(\d+)", name)
    if match is None:
        return None
    count = int(match.group(1))
    return count if 2 <= count <= MAX_CROSSING else None


def _crossing(count: int) -> list[dict[str, Any]]:
    centre, radius_m = np.array([5.0, 5.0]), 4.0
    angles = 2 * math.pi * np.arange(count) / count
    points = centre + radius_m * np.column_stack([np.cos(angles), np.sin(angles)])
    return [_flight(ROOM, [tuple(p), tuple(2 * centre - p)]) for p in np.round(points, 3)]


def _flight(world: dict[str, Any], xy: list[tuple[float, float]]) -> dict[str, Any]:
    """A mission from xy[0] (landed) up to CRUISE_M, then through the xy points at that height."""
    start = [xy[0][0], xy[0][1], 0.0]
    path = [start, [xy[0][0], xy[0][1], CRUISE_M], *([x, y, CRUISE_M] for x, y in xy[1:])]
    return {
        "version": 1,
        "world": world,
        "path": path,
        "goal_tolerance_m": 0.3,
        "p_bar": 0.03,
        "noise_scale": 1.0,
    }


def _windows() -> list[dict[str, Any]]:
    """3-Window's path east to west for two vehicles, and west to east for two more, their ends
    1.1-1.2 m apart at each side (two Hummingbirds' spheres and margins take 0.64 m: at 0.6 m apart
    one vehicle could not be at its goal while another was still at its start). The east ends are
    reached along their own rows (``EAST_ROW_X_M``, at the end's y), so that no vehicle's path passes
    within 0.9 m of another's goal: a vehicle parked at its goal never moves aside, and the rules
    cannot break a deadlock with it (straight from the last window, vehicle 4's path passed 0.63 m
    from vehicle 3's goal, 0.09 m between two Hummingbirds' spheres, and in wind it hovered short of
    its own goal). The starts are left at take-off: the west ends keep their straight legs (rows
    there put the vehicles waiting for the west window in the way of those leaving it).
    """
    shipped = example_mission("3-window")
    inner = [p for p in shipped["path"][2:-1]]  # the windows' approach points, east to west
    missions = []
    for y, west in ((0.8, False), (4.2, False), (1.9, True), (3.1, True)):
        east_end, west_end = [9.2, y, 0.9], [0.8, y, 1.3]
        route = [east_end, [EAST_ROW_X_M, y, 0.9], *inner, west_end]
        if west:
            route = route[::-1]
        path = [[*route[0][:2], 0.0], *route]
        missions.append({**_flight(shipped["world"], [(0, 0)]), "path": path})
    return missions
