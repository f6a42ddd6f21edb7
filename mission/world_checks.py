"""The checks of a mission's world (a mission's ``world``, or a world file): the lab's bounds, the
robot radius, the still obstacles and the moving ones with their trajectories and position
uncertainty, every problem listed by JSON path (:func:`check_world`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.geometry import MovingObstacle, Obstacle
from mission import json_checks as jc
from mission.limits import (
    MAX_COORDINATE_M,
    MAX_NAME_CHARS,
    MAX_OBSTACLES,
    MAX_POSITION_STD_M,
    MAX_ROBOT_RADIUS_M,
    MAX_TRAJECTORY_KNOTS,
    MAX_TRAJECTORY_TIME_S,
)
from mission.world import World, obstacle_from_dict

Array = NDArray[np.float64]
WORLD_KEYS = ("name", "bounds", "robot_radius_m", "obstacles")


def check_world(data: Any, where: str, problems: jc.Problems) -> World | None:
    if not isinstance(data, dict):
        problems.add(where, f"expected an object with {', '.join(WORLD_KEYS)}, got {jc.json_type(data)}")
        return None
    before = len(problems)
    jc.unknown_keys(data, WORLD_KEYS, where, problems)
    name = data.get("name", "")
    if not isinstance(name, str) or len(name) > MAX_NAME_CHARS:
        problems.add(f"{where}.name", f"expected a string of at most {MAX_NAME_CHARS} characters")
    lo, hi = _check_bounds(data.get("bounds"), f"{where}.bounds", problems)
    radius = jc.number(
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


def _check_bounds(data: Any, where: str, problems: jc.Problems) -> tuple[Array | None, Array | None]:
    if not isinstance(data, dict):
        problems.add(where, f'expected {{"lo": [x, y, z], "hi": [x, y, z]}}, got {jc.json_type(data)}')
        return None, None
    jc.unknown_keys(data, ("lo", "hi"), where, problems)
    lo = jc.vector(data.get("lo"), f"{where}.lo", None, problems)
    hi = jc.vector(data.get("hi"), f"{where}.hi", None if lo is None else lo.size, problems)
    if lo is None or hi is None:
        return None, None
    if np.any(lo >= hi):
        problems.add(where, f"lo {lo.tolist()} must be below hi {hi.tolist()} on every axis")
        return None, None
    if not _within_limits(lo, where, problems) or not _within_limits(hi, where, problems):
        return None, None
    return lo, hi


def _within_limits(v: Array, where: str, problems: jc.Problems) -> bool:
    """Every coordinate within +-MAX_COORDINATE_M (the lab and its obstacles)."""
    if np.all(np.abs(v) <= MAX_COORDINATE_M):
        return True
    problems.add(where, f"{jc.fmt(v)} is beyond the limit of {MAX_COORDINATE_M:g} m from the origin")
    return False


def _check_obstacles(
    data: Any, dim: int | None, where: str, problems: jc.Problems
) -> list[Obstacle | MovingObstacle]:
    if not isinstance(data, list):
        problems.add(where, f"expected a list of obstacles, got {jc.json_type(data)}")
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
    data: Any, dim: int | None, where: str, problems: jc.Problems
) -> Obstacle | MovingObstacle | None:
    if not isinstance(data, dict):
        problems.add(where, f"expected an obstacle object, got {jc.json_type(data)}")
        return None
    kind = data.get("type")
    before = len(problems)
    if "trajectory" in data:
        _check_moving(data, dim, where, problems)
    elif kind == "box":
        jc.unknown_keys(data, ("type", "lo", "hi", "rotation"), where, problems)
        lo = jc.vector(data.get("lo"), f"{where}.lo", dim, problems)
        hi = jc.vector(data.get("hi"), f"{where}.hi", dim if lo is None else lo.size, problems)
        if lo is not None and hi is not None and np.any(lo >= hi):
            problems.add(where, f"lo > hi: lo {lo.tolist()} must be below hi {hi.tolist()} on every axis")
        for corner in (c for c in (lo, hi) if c is not None):
            _within_limits(corner, where, problems)
        if data.get("rotation") is not None and lo is not None:
            jc.matrix(data["rotation"], f"{where}.rotation", lo.size, problems)
    elif kind == "sphere":
        jc.unknown_keys(data, ("type", "center", "radius"), where, problems)
        centre = jc.vector(data.get("center"), f"{where}.center", dim, problems)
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


def _check_radius(data: dict[str, Any], where: str, problems: jc.Problems) -> None:
    jc.number(
        data,
        "radius",
        where,
        problems,
        lambda v: 0 < v <= MAX_COORDINATE_M,
        f"in (0, {MAX_COORDINATE_M:g}] m",
    )


def _check_moving(data: dict[str, Any], dim: int | None, where: str, problems: jc.Problems) -> None:
    """A moving sphere (radius) or box (size, rotation) with its trajectory and position_std_m."""
    kind = data.get("type")
    shape_keys = {"box": ("size", "rotation"), "sphere": ("radius",)}
    if kind not in shape_keys:
        problems.add(f"{where}.type", f'expected "box" or "sphere", got {kind!r}')
        return
    jc.unknown_keys(data, ("type", *shape_keys[kind], "trajectory", "position_std_m"), where, problems)
    _check_trajectory(data["trajectory"], dim, f"{where}.trajectory", problems)
    if kind == "box":
        size = jc.vector(data.get("size"), f"{where}.size", dim, problems)
        if size is not None and not np.all((size > 0) & (size <= 2 * MAX_COORDINATE_M)):
            problems.add(f"{where}.size", f"every side must be in (0, {2 * MAX_COORDINATE_M:g}] m")
        if data.get("rotation") is not None and size is not None:
            jc.matrix(data["rotation"], f"{where}.rotation", size.size, problems)
    else:
        _check_radius(data, where, problems)
    if "position_std_m" in data:
        rule = f"in [0, {MAX_POSITION_STD_M:g}] m"
        jc.number(data, "position_std_m", where, problems, lambda v: 0 <= v <= MAX_POSITION_STD_M, rule)


def _check_trajectory(data: Any, dim: int | None, where: str, problems: jc.Problems) -> Array | None:
    """Knots [t, x, y(, z)]: times increasing in [0, MAX_TRAJECTORY_TIME_S] s, points within limits."""
    if not isinstance(data, list) or not data:
        problems.add(where, f"expected a non-empty list of [t, x, y, z] knots, got {jc.json_type(data)}")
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
                f"{where}[{i}]",
                f"expected [t, {'x, y, z' if dim == 3 else 'x, y'}], got {jc.json_type(knot)}",
            )
            return None
        values = [jc.as_float(v) for v in knot]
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
