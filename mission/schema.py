"""The mission format (version 1): parse and check a mission, listing every problem by JSON path.

A mission is a JSON object (all fields in ``docs/missions.md``)::

    {"version": 1, "vehicle": 1, "name": "3-window",
     "world": {"bounds": {...}, "robot_radius_m": 0.25, "obstacles": [...]},
     "path": [[9.2, 2.5, 0.0], [9.2, 2.5, 0.9], ...],
     "goal_tolerance_m": 0.3, "p_bar": 0.03, "noise_scale": 1.0}

:func:`parse_mission` never raises: on any input (bad UTF-8, bad JSON, wrong types, NaN, paths
through obstacles, oversized payloads, unknown versions) it returns ``(None, problems)`` with one
readable line per problem, e.g. ``path[3]: z is NaN`` or ``path[3]-path[4] passes through
world.obstacles[2]``. Path checks use the configuration-space obstacles (grown by the robot
radius), so a path that passes them keeps the robot's sphere off the workspace obstacles.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.geometry import Box, Obstacle, Sphere
from companion.jsonsafe import dumps
from mission import json_checks as jc
from mission.limits import (
    MAX_COORDINATE_M,
    MAX_GOAL_TOLERANCE_M,
    MAX_LISTED_PROBLEMS,
    MAX_NAME_CHARS,
    MAX_NOISE_SCALE,
    MAX_OBSTACLES,
    MAX_PATH_LENGTH_M,
    MAX_PAYLOAD_BYTES,
    MAX_POSITION_STD_M,
    MAX_ROBOT_RADIUS_M,
    MAX_TRAJECTORY_KNOTS,
    MAX_TRAJECTORY_TIME_S,
    MAX_WAYPOINTS,
    MIN_P_BAR,
)
from mission.world import World
from mission.world_checks import WORLD_KEYS, check_world

__all__ = [  # the format's names, and its limits (mission.limits) as mission.schema.MAX_*
    "MISSION_KEYS",
    "SCHEMA_VERSION",
    "SUPPORTED_VERSIONS",
    "WORLD_KEYS",
    "Mission",
    "MissionError",
    "load_mission",
    "load_world_file",
    "parse_mission",
    "segments_hit",
    "validate_world",
    "MAX_COORDINATE_M",
    "MAX_GOAL_TOLERANCE_M",
    "MAX_LISTED_PROBLEMS",
    "MAX_NAME_CHARS",
    "MAX_NOISE_SCALE",
    "MAX_OBSTACLES",
    "MAX_PATH_LENGTH_M",
    "MAX_PAYLOAD_BYTES",
    "MAX_POSITION_STD_M",
    "MAX_ROBOT_RADIUS_M",
    "MAX_TRAJECTORY_KNOTS",
    "MAX_TRAJECTORY_TIME_S",
    "MAX_WAYPOINTS",
    "MIN_P_BAR",
]
SCHEMA_VERSION = 1
SUPPORTED_VERSIONS = (1,)
MISSION_KEYS = (
    "version",
    "vehicle",
    "name",
    "world",
    "path",
    "goal_tolerance_m",
    "p_bar",
    "noise_scale",
    "take_over_airborne",
)

Array = NDArray[np.float64]


class MissionError(ValueError):
    """A mission that does not validate; ``problems`` lists every reason, one line each."""

    def __init__(self, problems: list[str], source: str = "mission") -> None:
        self.problems = list(problems)
        listed = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"{source}: {len(self.problems)} problem(s):\n{listed}")


@dataclass(frozen=True, eq=False)
class Mission:
    """A validated mission. ``path`` is a read-only (n, dim) array of waypoints in metres."""

    version: int
    vehicle: int
    name: str
    world: World
    path: Array
    goal_tolerance_m: float
    p_bar: float
    noise_scale: float
    # The operator takes over a vehicle that is in the air (armed, or off the floor): without it a
    # mission waits until the vehicle is disarmed on the floor (docs/safety.md).
    take_over_airborne: bool = False

    @property
    def dim(self) -> int:
        return int(self.path.shape[1])

    @property
    def start(self) -> Array:
        return self.path[0]

    @property
    def goal(self) -> Array:
        return self.path[-1]

    @property
    def path_length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum())

    @property
    def mission_id(self) -> str:
        """A content hash: the same mission always has the same id, a changed one a new id."""
        canonical = dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()[:12]

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "vehicle": self.vehicle,
            "name": self.name,
            "world": self.world.to_dict(),
            "path": self.path.tolist(),
            "goal_tolerance_m": self.goal_tolerance_m,
            "p_bar": self.p_bar,
            "noise_scale": self.noise_scale,
            **({"take_over_airborne": True} if self.take_over_airborne else {}),  # ids stay as they were
        }


# ---------------------------------------------------------------------------------------------
# Entry points


def parse_mission(data: dict[str, Any] | str | bytes) -> tuple[Mission | None, list[str]]:
    """Parse and check a mission (a dict, or JSON text/bytes): ``(mission, [])`` or ``(None, problems)``.

    Bad input never raises: every problem is listed (at most ``MAX_LISTED_PROBLEMS``, then a count
    of the rest). An exception is a bug of the validator, and is left to surface (fuzzing finds it;
    the companion's mission server catches, counts and reports it as an internal error).
    """
    problems = jc.Problems()
    obj = _decode(data, problems)
    mission = None if problems else _check_mission(obj, problems)
    if problems:
        return None, jc.truncated(problems)
    return mission, []


def validate_world(data: Any, where: str = "world") -> tuple[World | None, list[str]]:
    """Check a world object (the ``world`` of a mission, or a world file): ``(world, problems)``."""
    problems = jc.Problems()
    world = check_world(data, where, problems)
    return (None if problems else world), jc.truncated(problems)


def load_world_file(path: str | Path) -> World:
    """Read and check a world file (a world object, or a mission file's ``world``): the vehicle's
    map for ``lqgo companion --world``; raises :class:`MissionError` listing every problem."""
    path = Path(path)
    problems = jc.Problems()
    try:
        obj = _decode(path.read_bytes(), problems)
    except OSError as exc:
        raise MissionError([f"cannot read the file ({exc.strerror or exc})"], f"world {path}") from exc
    if not problems and isinstance(obj, dict) and "path" in obj and "world" in obj:
        obj = obj["world"]  # a mission file: its world
    world = None if problems else check_world(obj, "world", problems)
    if world is None:
        raise MissionError(jc.truncated(problems), f"world {path}")
    return world


def load_mission(path: str | Path) -> Mission:
    """Read and check a mission file; raises :class:`MissionError` listing every problem."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_PAYLOAD_BYTES:
            raise MissionError([_too_large(size)], str(path))
        raw = path.read_bytes()
    except OSError as exc:
        raise MissionError([f"cannot read the file ({exc.strerror or exc})"], str(path)) from exc
    mission, problems = parse_mission(raw)
    if mission is None:
        raise MissionError(problems, str(path))
    return mission


# ---------------------------------------------------------------------------------------------
# Decoding and top level


def _too_large(size: int) -> str:
    return f"mission: {size} bytes is larger than the limit of {MAX_PAYLOAD_BYTES} bytes"


def _decode(data: Any, problems: jc.Problems) -> Any:
    if isinstance(data, dict):
        return data
    if isinstance(data, (bytes, bytearray, memoryview)):
        raw = bytes(data)
        if len(raw) > MAX_PAYLOAD_BYTES:
            problems.append(_too_large(len(raw)))
            return None
        try:
            data = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            problems.add("mission", f"not UTF-8 text (bad byte at offset {exc.start})")
            return None
    if not isinstance(data, str):
        problems.add("mission", f"expected JSON text or an object, got {type(data).__name__}")
        return None
    if len(data) > MAX_PAYLOAD_BYTES:
        problems.append(_too_large(len(data.encode("utf-8", "replace"))))
        return None
    if not data.strip():
        problems.add("mission", "empty (expected a JSON object)")
        return None
    try:
        return json.loads(data)
    except json.JSONDecodeError as exc:
        problems.add("mission", f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}")
    except (ValueError, RecursionError) as exc:  # e.g. too many digits, nesting too deep
        problems.add("mission", f"not valid JSON: {exc}")
    return None


def _check_mission(obj: Any, problems: jc.Problems) -> Mission | None:
    if not isinstance(obj, dict):
        problems.add("mission", f"expected a JSON object, got {jc.json_type(obj)}")
        return None
    jc.unknown_keys(obj, MISSION_KEYS, "", problems)
    if "version" not in obj:
        problems.add("version", f"missing (this lqgo reads version {SCHEMA_VERSION})")
        return None
    version = obj["version"]
    if not jc.is_int(version) or version not in SUPPORTED_VERSIONS:
        supported = ", ".join(map(str, SUPPORTED_VERSIONS))
        problems.add("version", f"unknown version {version!r} (this lqgo reads version {supported})")
        return None  # the other fields have no defined meaning in an unknown version

    vehicle = obj.get("vehicle", 1)
    if not jc.is_int(vehicle) or not 1 <= vehicle <= 255:
        problems.add("vehicle", f"expected a MAVLink system id, an integer 1..255, got {vehicle!r}")
    name = obj.get("name", "")
    if not isinstance(name, str):
        problems.add("name", f"expected a string, got {jc.json_type(name)}")
    elif len(name) > MAX_NAME_CHARS:
        problems.add("name", f"{len(name)} characters is longer than the limit of {MAX_NAME_CHARS}")
    tolerance = jc.number(
        obj,
        "goal_tolerance_m",
        "",
        problems,
        lambda v: 0 < v <= MAX_GOAL_TOLERANCE_M,
        f"in (0, {MAX_GOAL_TOLERANCE_M:g}] m",
    )
    p_bar = jc.number(obj, "p_bar", "", problems, lambda v: MIN_P_BAR <= v <= 1, f"in [{MIN_P_BAR:g}, 1]")
    noise = jc.number(
        obj, "noise_scale", "", problems, lambda v: 0 <= v <= MAX_NOISE_SCALE, f"in [0, {MAX_NOISE_SCALE:g}]"
    )
    take_over = obj.get("take_over_airborne", False)
    if not isinstance(take_over, bool):
        problems.add("take_over_airborne", f"expected true or false, got {jc.json_type(take_over)}")

    world = path = None
    if "world" in obj:
        world = check_world(obj["world"], "world", problems)
    else:
        problems.add("world", "missing (an object with bounds, robot_radius_m, obstacles)")
    if "path" in obj:
        path = _check_path(obj["path"], world, problems)
    else:
        problems.add("path", "missing (a list of [x, y, z] waypoints in metres)")
    if problems or world is None or path is None:
        return None
    path.setflags(write=False)
    return Mission(version, vehicle, name, world, path, tolerance, p_bar, noise, take_over)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# The path


def _check_path(data: Any, world: World | None, problems: jc.Problems) -> Array | None:
    dim = None if world is None else world.dim
    if not isinstance(data, list):
        problems.add("path", f"expected a list of [x, y, z] waypoints, got {jc.json_type(data)}")
        return None
    if len(data) > MAX_WAYPOINTS:
        problems.add("path", f"{len(data)} waypoints is more than the limit of {MAX_WAYPOINTS}")
        return None
    before = len(problems)
    if len(data) < 2:
        problems.add("path", f"needs at least 2 waypoints (start and goal), got {len(data)}")
    points = [jc.vector(p, f"path[{k}]", dim, problems) for k, p in enumerate(data)]
    if world is None:
        problems.add("path", "not checked against the lab bounds and obstacles until the world is valid")
    if len(problems) > before or world is None:
        return None
    path = np.array(points, dtype=float)
    for k in np.flatnonzero(np.all(path[1:] == path[:-1], axis=1)):
        problems.add(f"path[{k + 1}]", f"repeats path[{k}] (a zero-length segment)")
    length_m = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    if length_m > MAX_PATH_LENGTH_M:
        problems.add("path", f"{length_m:.0f} m long, more than the limit of {MAX_PATH_LENGTH_M:g} m")
    _check_path_in_bounds(path, world, problems)
    _check_path_clear(path, world, problems)
    return path


def _check_path_in_bounds(path: Array, world: World, problems: jc.Problems) -> None:
    """Waypoints inside the lab, the robot's sphere off its walls and ceiling (the start may be landed)."""
    lo, hi, r = np.asarray(world.bounds_lo), np.asarray(world.bounds_hi), world.robot_radius_m
    box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi))
    for k, p in enumerate(path):
        if np.any(p < lo) or np.any(p > hi):
            problems.add(f"path[{k}]", f"{jc.fmt(p)} is outside the lab bounds {box}")
            continue
        floor_exempt = k == 0 and world.dim == 3
        for axis in range(world.dim):
            for side, wall in (("lo", lo[axis]), ("hi", hi[axis])):
                gap = abs(p[axis] - wall)
                if gap < r and not (floor_exempt and axis == 2 and side == "lo"):
                    problems.add(
                        f"path[{k}]",
                        f"{gap:.2f} m from the lab boundary {jc.AXES[axis]} = {wall:g}, "
                        f"closer than the robot radius {r:g} m",
                    )


def _check_path_clear(path: Array, world: World, problems: jc.Problems) -> None:
    """No waypoint inside, and no segment through, a configuration-space obstacle."""
    for j, obstacle in enumerate(world.configuration_obstacles()):
        grown = f"world.obstacles[{j}] (grown by the robot radius)"
        inside = obstacle.contains(path)
        for k in np.flatnonzero(inside):
            problems.add(f"path[{k}]", f"{jc.fmt(path[k])} is inside {grown}")
        crossing = segments_hit(obstacle, path[:-1], path[1:]) & ~inside[:-1] & ~inside[1:]
        for k in np.flatnonzero(crossing):
            problems.add(f"path[{k}]-path[{k + 1}]", f"passes through {grown}")


def segments_hit(obstacle: Obstacle, a: Array, b: Array) -> NDArray[np.bool_]:
    """For segments a[i]-b[i]: does the segment enter the obstacle's interior? Exact, vectorized."""
    if isinstance(obstacle, Sphere):
        d = b - a
        dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
        t = np.clip(np.einsum("ij,ij->i", obstacle.center - a, d) / dd, 0.0, 1.0)
        return np.linalg.norm(a + t[:, None] * d - obstacle.center, axis=1) < obstacle.radius
    assert isinstance(obstacle, Box)
    # Slab test in the box's own frame: the open box is the intersection of open slabs.
    p0 = (a - obstacle.center) @ obstacle.R + obstacle.center
    d = (b - a) @ obstacle.R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (obstacle.lo - p0) / d, (obstacle.hi - p0) / d
    parallel = d == 0.0
    inside_slab = (p0 > obstacle.lo) & (p0 < obstacle.hi)
    t_in = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2)).max(axis=1)
    t_out = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2)).min(axis=1)
    return (t_in < t_out) & (t_in < 1.0) & (t_out > 0.0)
