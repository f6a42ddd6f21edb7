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
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.geometry import Box, MovingObstacle, Obstacle, Sphere
from companion.jsonsafe import dumps
from mission.world import World, obstacle_from_dict

SCHEMA_VERSION = 1
SUPPORTED_VERSIONS = (1,)
# Size limits: a mission over any of them is rejected before it is looked at further.
MAX_PAYLOAD_BYTES = 1_000_000
MAX_WAYPOINTS = 1_000
MAX_OBSTACLES = 256
MAX_NAME_CHARS = 100
MAX_LISTED_PROBLEMS = 50  # further problems are summarized in one line
# Value limits: every number a mission brings is bounded, so none can make the controller's model
# unsolvable in flight (a noise scale of 1e6, a lab a light-year wide).
MAX_COORDINATE_M = 1_000.0  # |x|, |y|, |z| of the lab's bounds and of every obstacle
MAX_PATH_LENGTH_M = 10_000.0
MAX_NOISE_SCALE = 10.0  # the paper flies up to 5x
MAX_ROBOT_RADIUS_M = 5.0
MAX_GOAL_TOLERANCE_M = 10.0
MIN_P_BAR = 1e-6
MAX_TRAJECTORY_KNOTS = 1_000  # of one moving obstacle
MAX_TRAJECTORY_TIME_S = 1e6  # a knot's time, s of vehicle time
MAX_POSITION_STD_M = 10.0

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
WORLD_KEYS = ("name", "bounds", "robot_radius_m", "obstacles")
AXES = ("x", "y", "z")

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


class _Problems(list[str]):
    """The problems found so far, as ``"where: what"`` lines."""

    def add(self, where: str, what: str) -> None:
        self.append(f"{where}: {what}" if where else what)


# ---------------------------------------------------------------------------------------------
# Entry points


def parse_mission(data: dict[str, Any] | str | bytes) -> tuple[Mission | None, list[str]]:
    """Parse and check a mission (a dict, or JSON text/bytes): ``(mission, [])`` or ``(None, problems)``.

    Bad input never raises: every problem is listed (at most ``MAX_LISTED_PROBLEMS``, then a count
    of the rest). An exception is a bug of the validator, and is left to surface (fuzzing finds it;
    the companion's mission server catches, counts and reports it as an internal error).
    """
    problems = _Problems()
    obj = _decode(data, problems)
    mission = None if problems else _check_mission(obj, problems)
    if problems:
        return None, _truncated(problems)
    return mission, []


def validate_world(data: Any, where: str = "world") -> tuple[World | None, list[str]]:
    """Check a world object (the ``world`` of a mission, or a world file): ``(world, problems)``."""
    problems = _Problems()
    world = _check_world(data, where, problems)
    return (None if problems else world), _truncated(problems)


def load_world_file(path: str | Path) -> World:
    """Read and check a world file (a world object, or a mission file's ``world``): the vehicle's
    map for ``lqgo companion --world``; raises :class:`MissionError` listing every problem."""
    path = Path(path)
    problems = _Problems()
    try:
        obj = _decode(path.read_bytes(), problems)
    except OSError as exc:
        raise MissionError([f"cannot read the file ({exc.strerror or exc})"], f"world {path}") from exc
    if not problems and isinstance(obj, dict) and "path" in obj and "world" in obj:
        obj = obj["world"]  # a mission file: its world
    world = None if problems else _check_world(obj, "world", problems)
    if world is None:
        raise MissionError(_truncated(problems), f"world {path}")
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


def _decode(data: Any, problems: _Problems) -> Any:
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


def _check_mission(obj: Any, problems: _Problems) -> Mission | None:
    if not isinstance(obj, dict):
        problems.add("mission", f"expected a JSON object, got {_json_type(obj)}")
        return None
    _unknown_keys(obj, MISSION_KEYS, "", problems)
    if "version" not in obj:
        problems.add("version", f"missing (this lqgo reads version {SCHEMA_VERSION})")
        return None
    version = obj["version"]
    if not _is_int(version) or version not in SUPPORTED_VERSIONS:
        supported = ", ".join(map(str, SUPPORTED_VERSIONS))
        problems.add("version", f"unknown version {version!r} (this lqgo reads version {supported})")
        return None  # the other fields have no defined meaning in an unknown version

    vehicle = obj.get("vehicle", 1)
    if not _is_int(vehicle) or not 1 <= vehicle <= 255:
        problems.add("vehicle", f"expected a MAVLink system id, an integer 1..255, got {vehicle!r}")
    name = obj.get("name", "")
    if not isinstance(name, str):
        problems.add("name", f"expected a string, got {_json_type(name)}")
    elif len(name) > MAX_NAME_CHARS:
        problems.add("name", f"{len(name)} characters is longer than the limit of {MAX_NAME_CHARS}")
    tolerance = _number(
        obj,
        "goal_tolerance_m",
        "",
        problems,
        lambda v: 0 < v <= MAX_GOAL_TOLERANCE_M,
        f"in (0, {MAX_GOAL_TOLERANCE_M:g}] m",
    )
    p_bar = _number(obj, "p_bar", "", problems, lambda v: MIN_P_BAR <= v <= 1, f"in [{MIN_P_BAR:g}, 1]")
    noise = _number(
        obj, "noise_scale", "", problems, lambda v: 0 <= v <= MAX_NOISE_SCALE, f"in [0, {MAX_NOISE_SCALE:g}]"
    )
    take_over = obj.get("take_over_airborne", False)
    if not isinstance(take_over, bool):
        problems.add("take_over_airborne", f"expected true or false, got {_json_type(take_over)}")

    world = path = None
    if "world" in obj:
        world = _check_world(obj["world"], "world", problems)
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
# The world


def _check_world(data: Any, where: str, problems: _Problems) -> World | None:
    if not isinstance(data, dict):
        problems.add(where, f"expected an object with {', '.join(WORLD_KEYS)}, got {_json_type(data)}")
        return None
    before = len(problems)
    _unknown_keys(data, WORLD_KEYS, where, problems)
    name = data.get("name", "")
    if not isinstance(name, str) or len(name) > MAX_NAME_CHARS:
        problems.add(f"{where}.name", f"expected a string of at most {MAX_NAME_CHARS} characters")
    lo, hi = _check_bounds(data.get("bounds"), f"{where}.bounds", problems)
    radius = _number(
        data,
        "robot_radius_m",
        where,
        problems,
        lambda v: 0 <= v <= MAX_ROBOT_RADIUS_M,
        f"in [0, {MAX_ROBOT_RADIUS_M:g}] m",
    )
    dim = None if lo is None else lo.size
    obstacles = _check_obstacles(data.get("obstacles", []), dim, f"{where}.obstacles", problems)
    if len(problems) > before or lo is None or hi is None or radius is None:
        return None
    still = tuple(o for o in obstacles if not isinstance(o, MovingObstacle))
    moving = tuple(o for o in obstacles if isinstance(o, MovingObstacle))
    return World(still, lo, hi, radius, name, moving)


def _check_bounds(data: Any, where: str, problems: _Problems) -> tuple[Array | None, Array | None]:
    if not isinstance(data, dict):
        problems.add(where, f'expected {{"lo": [x, y, z], "hi": [x, y, z]}}, got {_json_type(data)}')
        return None, None
    _unknown_keys(data, ("lo", "hi"), where, problems)
    lo = _vector(data.get("lo"), f"{where}.lo", None, problems)
    hi = _vector(data.get("hi"), f"{where}.hi", None if lo is None else lo.size, problems)
    if lo is None or hi is None:
        return None, None
    if np.any(lo >= hi):
        problems.add(where, f"lo {lo.tolist()} must be below hi {hi.tolist()} on every axis")
        return None, None
    if not _within_limits(lo, where, problems) or not _within_limits(hi, where, problems):
        return None, None
    return lo, hi


def _within_limits(v: Array, where: str, problems: _Problems) -> bool:
    """Every coordinate within +-MAX_COORDINATE_M (the lab and its obstacles)."""
    if np.all(np.abs(v) <= MAX_COORDINATE_M):
        return True
    problems.add(where, f"{_fmt(v)} is beyond the limit of {MAX_COORDINATE_M:g} m from the origin")
    return False


def _check_obstacles(
    data: Any, dim: int | None, where: str, problems: _Problems
) -> list[Obstacle | MovingObstacle]:
    if not isinstance(data, list):
        problems.add(where, f"expected a list of obstacles, got {_json_type(data)}")
        return []
    if len(data) > MAX_OBSTACLES:
        problems.add(where, f"{len(data)} obstacles is more than the limit of {MAX_OBSTACLES}")
        return []
    obstacles = []
    for i, item in enumerate(data):
        obstacle = _check_obstacle(item, dim, f"{where}[{i}]", problems)
        if obstacle is not None:
            obstacles.append(obstacle)
    return obstacles


def _check_obstacle(
    data: Any, dim: int | None, where: str, problems: _Problems
) -> Obstacle | MovingObstacle | None:
    if not isinstance(data, dict):
        problems.add(where, f"expected an obstacle object, got {_json_type(data)}")
        return None
    kind = data.get("type")
    before = len(problems)
    if "trajectory" in data:
        _check_moving(data, dim, where, problems)
    elif kind == "box":
        _unknown_keys(data, ("type", "lo", "hi", "rotation"), where, problems)
        lo = _vector(data.get("lo"), f"{where}.lo", dim, problems)
        hi = _vector(data.get("hi"), f"{where}.hi", dim if lo is None else lo.size, problems)
        if lo is not None and hi is not None and np.any(lo >= hi):
            problems.add(where, f"lo > hi: lo {lo.tolist()} must be below hi {hi.tolist()} on every axis")
        for corner in (c for c in (lo, hi) if c is not None):
            _within_limits(corner, where, problems)
        if data.get("rotation") is not None and lo is not None:
            _matrix(data["rotation"], f"{where}.rotation", lo.size, problems)
    elif kind == "sphere":
        _unknown_keys(data, ("type", "center", "radius"), where, problems)
        centre = _vector(data.get("center"), f"{where}.center", dim, problems)
        if centre is not None:
            _within_limits(centre, f"{where}.center", problems)
        _check_radius(data, where, problems)
    else:
        problems.add(f"{where}.type", f'expected "box" or "sphere", got {kind!r}')
    if len(problems) > before:
        return None
    try:
        return obstacle_from_dict(data)
    except ValueError as exc:  # what only the geometry can tell, e.g. a rotation that is not one
        problems.add(where, str(exc))
        return None


def _check_radius(data: dict[str, Any], where: str, problems: _Problems) -> None:
    _number(
        data,
        "radius",
        where,
        problems,
        lambda v: 0 < v <= MAX_COORDINATE_M,
        f"in (0, {MAX_COORDINATE_M:g}] m",
    )


def _check_moving(data: dict[str, Any], dim: int | None, where: str, problems: _Problems) -> None:
    """A moving sphere (radius) or box (size, rotation) with its trajectory and position_std_m."""
    kind = data.get("type")
    shape_keys = {"box": ("size", "rotation"), "sphere": ("radius",)}
    if kind not in shape_keys:
        problems.add(f"{where}.type", f'expected "box" or "sphere", got {kind!r}')
        return
    _unknown_keys(data, ("type", *shape_keys[kind], "trajectory", "position_std_m"), where, problems)
    _check_trajectory(data["trajectory"], dim, f"{where}.trajectory", problems)
    if kind == "box":
        size = _vector(data.get("size"), f"{where}.size", dim, problems)
        if size is not None and not np.all((size > 0) & (size <= 2 * MAX_COORDINATE_M)):
            problems.add(f"{where}.size", f"every side must be in (0, {2 * MAX_COORDINATE_M:g}] m")
        if data.get("rotation") is not None and size is not None:
            _matrix(data["rotation"], f"{where}.rotation", size.size, problems)
    else:
        _check_radius(data, where, problems)
    if "position_std_m" in data:
        rule = f"in [0, {MAX_POSITION_STD_M:g}] m"
        _number(data, "position_std_m", where, problems, lambda v: 0 <= v <= MAX_POSITION_STD_M, rule)


def _check_trajectory(data: Any, dim: int | None, where: str, problems: _Problems) -> Array | None:
    """Knots [t, x, y(, z)]: times increasing in [0, MAX_TRAJECTORY_TIME_S] s, points within limits."""
    if not isinstance(data, list) or not data:
        problems.add(where, f"expected a non-empty list of [t, x, y, z] knots, got {_json_type(data)}")
        return None
    if len(data) > MAX_TRAJECTORY_KNOTS:
        problems.add(where, f"{len(data)} knots is more than the limit of {MAX_TRAJECTORY_KNOTS}")
        return None
    width = None if dim is None else dim + 1
    rows = []
    for i, knot in enumerate(data):
        ok_shape = isinstance(knot, (list, tuple)) and (len(knot) == width if width else len(knot) in (3, 4))
        if not ok_shape:
            problems.add(
                f"{where}[{i}]", f"expected [t, {'x, y, z' if dim == 3 else 'x, y'}], got {_json_type(knot)}"
            )
            return None
        values = [_float(v) for v in knot]
        if any(v is None or not math.isfinite(v) for v in values):
            problems.add(f"{where}[{i}]", "every entry must be a finite number")
            return None
        rows.append(values)
        width = len(knot)
    knots = np.array(rows)
    t = knots[:, 0]
    if np.any(t < 0) or np.any(t > MAX_TRAJECTORY_TIME_S):
        problems.add(where, f"knot times must be in [0, {MAX_TRAJECTORY_TIME_S:g}] s of vehicle time")
        return None
    if np.any(np.diff(t) <= 0):
        problems.add(where, f"knot times must increase, got {t.tolist()[:10]}")
        return None
    if np.any(np.abs(knots[:, 1:]) > MAX_COORDINATE_M):
        problems.add(where, f"a point is beyond the limit of {MAX_COORDINATE_M:g} m from the origin")
        return None
    return knots


# ---------------------------------------------------------------------------------------------
# The path


def _check_path(data: Any, world: World | None, problems: _Problems) -> Array | None:
    dim = None if world is None else world.dim
    if not isinstance(data, list):
        problems.add("path", f"expected a list of [x, y, z] waypoints, got {_json_type(data)}")
        return None
    if len(data) > MAX_WAYPOINTS:
        problems.add("path", f"{len(data)} waypoints is more than the limit of {MAX_WAYPOINTS}")
        return None
    before = len(problems)
    if len(data) < 2:
        problems.add("path", f"needs at least 2 waypoints (start and goal), got {len(data)}")
    points = [_vector(p, f"path[{k}]", dim, problems) for k, p in enumerate(data)]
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


def _check_path_in_bounds(path: Array, world: World, problems: _Problems) -> None:
    """Waypoints inside the lab, the robot's sphere off its walls and ceiling (the start may be landed)."""
    lo, hi, r = np.asarray(world.bounds_lo), np.asarray(world.bounds_hi), world.robot_radius_m
    box = " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi))
    for k, p in enumerate(path):
        if np.any(p < lo) or np.any(p > hi):
            problems.add(f"path[{k}]", f"{_fmt(p)} is outside the lab bounds {box}")
            continue
        floor_exempt = k == 0 and world.dim == 3
        for axis in range(world.dim):
            for side, wall in (("lo", lo[axis]), ("hi", hi[axis])):
                gap = abs(p[axis] - wall)
                if gap < r and not (floor_exempt and axis == 2 and side == "lo"):
                    problems.add(
                        f"path[{k}]",
                        f"{gap:.2f} m from the lab boundary {AXES[axis]} = {wall:g}, "
                        f"closer than the robot radius {r:g} m",
                    )


def _check_path_clear(path: Array, world: World, problems: _Problems) -> None:
    """No waypoint inside, and no segment through, a configuration-space obstacle."""
    for j, obstacle in enumerate(world.configuration_obstacles()):
        grown = f"world.obstacles[{j}] (grown by the robot radius)"
        inside = obstacle.contains(path)
        for k in np.flatnonzero(inside):
            problems.add(f"path[{k}]", f"{_fmt(path[k])} is inside {grown}")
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


# ---------------------------------------------------------------------------------------------
# Field helpers


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _json_type(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


def _float(v: Any) -> float | None:
    """A JSON number as a float (None when it is not a number or does not fit in one)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:
        return None


def _bad_number(v: Any) -> str:
    if _is_int(v):
        return "is too large"
    f = _float(v)
    if f is None:
        return f"is {_json_type(v)}, not a number"
    return "is NaN" if math.isnan(f) else "is infinite"


def _number(
    obj: dict[str, Any], key: str, where: str, problems: _Problems, ok: Any, rule: str
) -> float | None:
    at = f"{where}.{key}" if where else key
    if key not in obj:
        problems.add(at, f"missing (expected a number {rule})")
        return None
    v = _float(obj[key])
    if v is None or not math.isfinite(v):
        problems.add(at, f"{_bad_number(obj[key])} (expected a number {rule})")
        return None
    if not ok(v):
        problems.add(at, f"{v:g} is out of range (expected {rule})")
        return None
    return v


def _vector(v: Any, where: str, dim: int | None, problems: _Problems) -> Array | None:
    """A list of ``dim`` finite numbers (2 or 3 when ``dim`` is None), named x, y, z in problems."""
    want = "[x, y, z]" if dim == 3 else "[x, y]" if dim == 2 else "[x, y] or [x, y, z]"
    if not isinstance(v, (list, tuple)):
        problems.add(where, f"expected {want} in metres, got {_json_type(v)}")
        return None
    if (dim is not None and len(v) != dim) or (dim is None and len(v) not in (2, 3)):
        problems.add(where, f"expected {want} ({dim or '2 or 3'} numbers), got {len(v)}")
        return None
    ok = True
    for axis, item in enumerate(v):
        f = _float(item)
        if f is None or not math.isfinite(f):
            problems.add(where, f"{AXES[axis]} {_bad_number(item)}")
            ok = False
    return np.array([float(x) for x in v]) if ok else None


def _matrix(v: Any, where: str, dim: int, problems: _Problems) -> None:
    if not isinstance(v, (list, tuple)) or len(v) != dim:
        problems.add(
            where, f"expected a {dim}x{dim} rotation matrix (a list of {dim} rows), got {_json_type(v)}"
        )
        return
    for i, row in enumerate(v):
        if not isinstance(row, (list, tuple)) or len(row) != dim:
            problems.add(f"{where}[{i}]", f"expected a row of {dim} numbers, got {_json_type(row)}")
        elif any(f is None or not math.isfinite(f) for f in map(_float, row)):
            problems.add(f"{where}[{i}]", "every entry must be a finite number")


def _unknown_keys(obj: dict[str, Any], allowed: tuple[str, ...], where: str, problems: _Problems) -> None:
    for key in obj:
        if key not in allowed:
            at = f"{where}.{key}" if where else str(key)
            problems.add(at[:80], f"unknown field (expected one of {', '.join(allowed)})")


def _fmt(p: Array) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in p) + ")"


def _truncated(problems: list[str]) -> list[str]:
    if len(problems) <= MAX_LISTED_PROBLEMS:
        return list(problems)
    rest = len(problems) - MAX_LISTED_PROBLEMS
    return problems[:MAX_LISTED_PROBLEMS] + [f"... and {rest} more problem(s)"]
