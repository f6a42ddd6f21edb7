"""Worlds: the obstacle geometry of a lab, in the paper's world frame (x east, y north, z up; m).

A world is the ``world`` object of a mission (see ``docs/missions.md``), or a file holding just
that object::

    {"bounds": {"lo": [0, 0, 0], "hi": [10, 5, 3]},
     "robot_radius_m": 0.25,
     "obstacles": [{"type": "box", "lo": [..], "hi": [..]},
                   {"type": "box", "lo": [..], "hi": [..], "rotation": [[..], [..], [..]]},
                   {"type": "sphere", "center": [..], "radius": 0.4},
                   {"type": "sphere", "radius": 0.3, "position_std_m": 0.05,
                    "trajectory": [[0, x, y, z], [8, x, y, z]]},
                   {"type": "box", "size": [1, 0.2, 2], "trajectory": [[t, x, y, z], ...]}]}

An obstacle with a ``trajectory`` moves: its centre follows the piecewise-linear knots
``[t, x, y, z]`` (t in s of vehicle time, the simulator's clock since boot; held at the ends), a
moving box given by its ``size`` (m, along its own axes) and optional ``rotation``, and the
companion knows its position to within ``position_std_m`` (m, one standard deviation along each
axis; 0 when left out). Those are :attr:`World.moving`; :attr:`World.obstacles` are the still ones.
Obstacles are workspace geometry; :meth:`World.configuration_obstacles` adds the robot radius.
Validation with every problem listed lives in :mod:`mission.schema`; this module only builds.

The map belongs to the vehicle (docs/safety.md): ``lqgo companion --world FILE`` knows one, and a
mission's world must keep it (:func:`world_problems`): the same or a smaller lab, the same or a
larger robot radius, and every known obstacle unchanged; a mission may add obstacles, never
remove, move or shrink one. A world is named by its optional ``name`` and by
:func:`world_sha256`, the hash of its geometry.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.geometry import Box, MovingObstacle, Obstacle, Sphere, inflate
from companion.jsonsafe import dumps


@dataclass(frozen=True)
class World:
    """Obstacles (workspace frame), lab bounds (lo, hi), the robot's encapsulating radius and the
    moving obstacles (``moving``: shapes centred at the origin, moved along their trajectories)."""

    obstacles: tuple[Obstacle, ...] = ()
    bounds_lo: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0]))
    bounds_hi: np.ndarray = field(default_factory=lambda: np.array([10.0, 5.0, 3.0]))
    robot_radius_m: float = 0.25
    name: str = ""
    moving: tuple[MovingObstacle, ...] = ()

    @property
    def dim(self) -> int:
        return int(np.asarray(self.bounds_lo).size)

    def configuration_obstacles(self) -> list[Obstacle]:
        """The obstacles grown by the robot radius: the configuration-space obstacles O."""
        return inflate(self.obstacles, self.robot_radius_m)

    def configuration_moving(self, margin_m: float = 0.0) -> list[MovingObstacle]:
        """The moving obstacles grown by the robot radius (and ``margin_m``)."""
        return [o.inflated(self.robot_radius_m + margin_m) for o in self.moving]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "World":
        """Build from the JSON object (assumed valid: see :func:`mission.schema.validate_world`).

        A missing field keeps the dataclass default.
        """
        default = cls()
        bounds = data.get("bounds", {})
        every = [obstacle_from_dict(o) for o in data.get("obstacles", [])]
        return cls(
            obstacles=tuple(o for o in every if not isinstance(o, MovingObstacle)),
            moving=tuple(o for o in every if isinstance(o, MovingObstacle)),
            bounds_lo=np.asarray(bounds.get("lo", default.bounds_lo), dtype=float),
            bounds_hi=np.asarray(bounds.get("hi", default.bounds_hi), dtype=float),
            robot_radius_m=float(data.get("robot_radius_m", default.robot_radius_m)),
            name=str(data.get("name", default.name)),
        )

    def to_dict(self) -> dict[str, Any]:
        geometry = {
            "bounds": {"lo": np.asarray(self.bounds_lo).tolist(), "hi": np.asarray(self.bounds_hi).tolist()},
            "robot_radius_m": self.robot_radius_m,
            "obstacles": [obstacle_to_dict(o) for o in (*self.obstacles, *self.moving)],
        }
        return {"name": self.name, **geometry} if self.name else geometry  # unnamed: ids as they were

    def describe(self) -> str:
        """``name (sha256 ...)`` for messages."""
        return f"{self.name or 'unnamed'} (sha256 {world_sha256(self)})"


def world_sha256(world: World) -> str:
    """The first 16 hex digits of the SHA-256 of the world's geometry (bounds, robot radius,
    obstacles, canonical JSON; its name left out): two worlds with the same hash are the same map."""
    geometry = {key: value for key, value in world.to_dict().items() if key != "name"}
    canonical = dumps(geometry, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def world_problems(known: World, planned: World) -> list[str]:
    """Why a mission planned for ``planned`` may not fly in the vehicle's ``known`` world: empty if
    ``planned`` keeps it (module docstring). Obstacles are compared to the micrometre."""
    if world_sha256(planned) == world_sha256(known):
        return []
    where = f"world: planned for {planned.describe()}, this vehicle flies {known.describe()}"
    problems = []
    lo, hi = np.asarray(planned.bounds_lo, dtype=float), np.asarray(planned.bounds_hi, dtype=float)
    if lo.shape != np.shape(known.bounds_lo) or np.any(lo < known.bounds_lo) or np.any(hi > known.bounds_hi):
        problems.append(f"{where}: its bounds {lo.tolist()} - {hi.tolist()} reach outside the known lab")
    if planned.robot_radius_m < known.robot_radius_m:
        problems.append(
            f"{where}: robot radius {planned.robot_radius_m:g} m is smaller than the known "
            f"{known.robot_radius_m:g} m"
        )
    kept = {_obstacle_key(o) for o in (*planned.obstacles, *planned.moving)}
    for i, obstacle in enumerate((*known.obstacles, *known.moving)):
        if _obstacle_key(obstacle) not in kept:
            problems.append(
                f"{where}: known obstacle {i} {_obstacle_key(obstacle)} is missing, moved or shrunk "
                "(a mission may add obstacles, never remove or change one)"
            )
    return problems


def _obstacle_key(o: Obstacle | MovingObstacle) -> str:
    """An obstacle as canonical JSON, rounded to the micrometre."""
    rounded = json.loads(dumps(obstacle_to_dict(o)), parse_float=lambda v: round(float(v), 6))
    return dumps(rounded, sort_keys=True, separators=(",", ":"))


def obstacle_from_dict(o: dict[str, Any]) -> Obstacle | MovingObstacle:
    kind = o.get("type")
    if "trajectory" in o:
        return _moving_from_dict(o)
    if kind == "box":
        return Box(o["lo"], o["hi"], o.get("rotation"))
    if kind == "sphere":
        return Sphere(o["center"], o["radius"])
    raise ValueError(f"unknown obstacle type {kind!r} (expected 'box' or 'sphere')")


def _moving_from_dict(o: dict[str, Any]) -> MovingObstacle:
    """A moving obstacle: its shape centred at the origin, the trajectory its centre's."""
    kind, dim = o.get("type"), len(o["trajectory"][0]) - 1
    if kind == "box":
        half = 0.5 * np.asarray(o["size"], dtype=float)
        shape: Obstacle = Box(-half, half, o.get("rotation"))
    elif kind == "sphere":
        shape = Sphere(np.zeros(dim), o["radius"])
    else:
        raise ValueError(f"unknown obstacle type {kind!r} (expected 'box' or 'sphere')")
    return MovingObstacle.isotropic(shape, o["trajectory"], float(o.get("position_std_m", 0.0)))


def _moving_to_dict(o: MovingObstacle) -> dict[str, Any]:
    std = float(np.sqrt(o.cov_m2[0, 0, 0]))
    if not np.allclose(o.cov_m2, std**2 * np.eye(o.dim)):
        raise ValueError(
            "a world's moving obstacle has one position standard deviation (isotropic, constant)"
        )
    shape = o.shape
    if isinstance(shape, Box):
        d: dict[str, Any] = {"type": "box", "size": (shape.hi - shape.lo).tolist()}
        if shape.rotation is not None:
            d["rotation"] = np.asarray(shape.rotation).tolist()
    else:
        d = {"type": "sphere", "radius": shape.radius}
    d["trajectory"] = np.column_stack([o.times_s, o.translation_m]).tolist()
    return {**d, "position_std_m": std} if std > 0 else d


def obstacle_to_dict(o: Obstacle | MovingObstacle) -> dict[str, Any]:
    if isinstance(o, MovingObstacle):
        return _moving_to_dict(o)
    if isinstance(o, Box):
        d: dict[str, Any] = {"type": "box", "lo": o.lo.tolist(), "hi": o.hi.tolist()}
        if o.rotation is not None:
            d["rotation"] = np.asarray(o.rotation).tolist()
        return d
    return {"type": "sphere", "center": o.center.tolist(), "radius": o.radius}


def load_world(source: str | Path | dict[str, Any]) -> World:
    """A world from a dict, a world JSON file, or a mission JSON file (its ``world`` key)."""
    data = source if isinstance(source, dict) else json.loads(Path(source).read_text())
    if "world" in data:
        data = data["world"]
    return World.from_dict(data)
