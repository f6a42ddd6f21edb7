"""Other vehicles as moving obstacles: the predictions vehicles share, and the rules for using them.

Every cycle each companion publishes its closed-loop prediction toward the target it chose (Eq.
22-24: the mean configuration and its covariance S(t) over the horizon) as a
:class:`SharedPrediction` on ``lqgo/<vehicle-id>/prediction`` (wire form in docs/zenoh.md). Every
other companion treats it as a moving sphere of both vehicles' radii whose centre is distributed
N(mean(t), S(t)) (:func:`neighbour_obstacle`), so its own chance constraint holds on the relative
Gaussian of the two (the moving-obstacle selection of :mod:`companion.lqg.selector`):

* **fresh** (younger than ``silent_after_s``): the prediction as published, its covariance grown
  by (``stale_growth_mps`` x its age)^2 on every axis (a late prediction is a less certain one),
  the mean held at its last point past the prediction's horizon;
* **silent** (older): a keep-out sphere around the last position heard, its radius growing by
  ``keep_out_growth_mps`` per second of silence up to ``keep_out_max_m`` more: a vehicle that
  stopped talking may still be flying.

Two rules share the avoidance between vehicles (docs/how-it-works.md, "Other vehicles"):

* **keep right** (:func:`keep_right_lane`): while another vehicle is within ``encounter_m`` ahead, a
  vehicle selects along its guiding path shifted ``keep_right_m`` to its right (horizontally). Two
  vehicles facing each other both move to their own right, so they pass left side to left side
  instead of both swerving the same way or stopping nose to nose.
* **right of way by id**: every vehicle re-plans every cycle, so a prediction is a promise kept for
  one cycle only; when two vehicles both trust each other's, both may re-plan into the same place.
  So the one of higher MAVLink system id gives way: it takes the other's prediction as less certain
  than sent, its standard deviation grown by ``give_way_growth`` per metre the other predicts
  flying (a hovering vehicle's prediction stays as sent: it is not about to move), while the one
  of lower id takes it as sent. The yielding vehicle keeps the wider berth, so the two no longer
  re-plan into each other, and one of them always goes first.
* **backing off in a one-lane passage**: the lane narrows where it would run into a wall
  (:func:`keep_right_path`); a vehicle held short of its way with another near shares
  ``waiting``, and one of higher id within ``encounter_m`` ahead of it backs along its own path
  (:func:`gives_way`, ``back_off_m``) until the other moves again.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from companion.geometry import MovingObstacle, ObstacleUnion, Sphere
from companion.lqg import GuidingPath

Array = NDArray[np.float64]

PREDICTION_VERSION = 1
MAX_PREDICTION_POINTS = 200
MAX_PREDICTION_BYTES = 64_000
STILL_M = 0.1  # a prediction that keeps within this of its start (m) is of a vehicle going nowhere
_UPPER = np.triu_indices(3)  # the covariance's 6 upper-triangle entries, row by row


@dataclass(frozen=True)
class SharedPrediction:
    """One vehicle's prediction as it is shared: from its estimate at vehicle time ``time_s`` (s),
    the mean configuration ``mean_m`` (k, 3) and covariance ``cov_m2`` (k, 3, 3) at ``times_s``
    (k,) seconds later (the first 0: the estimate itself), in the world frame (x east, y north,
    z up; m), the radius of the vehicle's sphere ``radius_m`` (m), and whether it is ``waiting``
    for other vehicles to clear its way."""

    vehicle: int
    time_s: float
    radius_m: float
    times_s: Array
    mean_m: Array
    cov_m2: Array
    waiting: bool = False  # held short of its way by other vehicles (it would go further if it could)

    @property
    def position_m(self) -> Array:
        """The estimate's position when the prediction was made."""
        return self.mean_m[0]

    @cached_property
    def travel_m(self) -> Array:
        """How far each predicted mean is from the first, the estimate (k,) (m)."""
        return np.linalg.norm(self.mean_m - self.mean_m[0], axis=1)

    @property
    def still(self) -> bool:
        """Whether the prediction stays within ``STILL_M`` of where it starts (a vehicle hovering
        at its goal or waiting: it means to go nowhere)."""
        return bool(self.travel_m.max() < STILL_M)

    def to_json(self) -> bytes:
        """The compact wire form (docs/zenoh.md): positions to the millimetre, covariances as their
        six upper-triangle entries."""
        return json.dumps(
            {
                "version": PREDICTION_VERSION,
                "vehicle": self.vehicle,
                "time_s": round(float(self.time_s), 4),
                "radius_m": round(float(self.radius_m), 4),
                "times_s": np.round(self.times_s, 4).tolist(),
                "mean_m": np.round(self.mean_m, 3).tolist(),
                "cov_m2": np.round(self.cov_m2[:, _UPPER[0], _UPPER[1]], 7).tolist(),
                "waiting": bool(self.waiting),
            },
            separators=(",", ":"),
        ).encode()

    @classmethod
    def from_json(cls, payload: bytes | str) -> "SharedPrediction":
        """Decode and check a shared prediction; ValueError saying what is wrong."""
        if len(payload) > MAX_PREDICTION_BYTES:
            raise ValueError(
                f"prediction of {len(payload)} bytes is over the limit of {MAX_PREDICTION_BYTES}"
            )
        try:
            data = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"prediction is not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError("prediction must be a JSON object")
        if data.get("version") != PREDICTION_VERSION:
            raise ValueError(
                f"prediction version {data.get('version')!r}; this lqgo reads {PREDICTION_VERSION}"
            )
        vehicle = data.get("vehicle")
        if isinstance(vehicle, bool) or not isinstance(vehicle, int) or not 1 <= vehicle <= 255:
            raise ValueError(f"prediction vehicle must be a MAVLink system id 1-255, got {vehicle!r}")
        time_s, radius_m = _finite(data, "time_s"), _finite(data, "radius_m")
        if not 0 < radius_m <= 5.0:
            raise ValueError(f"prediction radius_m must be in (0, 5] m, got {radius_m}")
        times = _array(data, "times_s", (-1,))
        k = len(times)
        if not 1 <= k <= MAX_PREDICTION_POINTS or times[0] != 0 or np.any(np.diff(times) <= 0):
            raise ValueError(f"prediction times_s must rise from 0 in 1-{MAX_PREDICTION_POINTS} points")
        mean = _array(data, "mean_m", (k, 3))
        upper = _array(data, "cov_m2", (k, 6))
        cov = np.zeros((k, 3, 3))
        cov[:, _UPPER[0], _UPPER[1]] = upper
        cov[:, _UPPER[1], _UPPER[0]] = upper
        if np.any(np.linalg.eigvalsh(cov)[:, 0] < -1e-6):
            raise ValueError("prediction cov_m2 must be positive semi-definite")
        waiting = data.get("waiting", False)  # optional: a sender without it is not waiting
        if not isinstance(waiting, bool):
            raise ValueError(f"prediction waiting must be true or false, got {waiting!r:.40}")
        return cls(vehicle, time_s, radius_m, times, mean, cov, waiting)


def _finite(data: dict[str, Any], key: str) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"prediction {key} must be a finite number, got {value!r:.40}")
    return float(value)


def _array(data: dict[str, Any], key: str, shape: tuple[int, ...]) -> Array:
    try:
        values = np.asarray(data.get(key), dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"prediction {key} must be numbers") from None
    if values.shape != shape and not (shape == (-1,) and values.ndim == 1):
        raise ValueError(f"prediction {key} must have shape {shape}, got {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"prediction {key} must be finite")
    return values


@dataclass(frozen=True)
class NeighbourConfig:
    """How other vehicles' predictions are used (module docstring)."""

    stale_growth_mps: float = 0.5  # a fresh prediction's std grows this much per second of its age
    silent_after_s: float = 1.0  # older than this: a keep-out sphere around its last position
    keep_out_growth_mps: float = 1.0  # the keep-out sphere's radius grows this much per second...
    keep_out_max_m: float = 3.0  # ...up to this much
    encounter_m: float = 3.0  # another vehicle this near ahead: keep right
    keep_right_m: float = 0.6  # the lane's offset to the right of the guiding path (m)
    keep_right_hold_s: float = 1.5  # stay in the lane this long after the last encounter
    # a vehicle whose target is less than this ahead of it along its path, with another near, waits
    wait_m: float = 0.3
    back_off_m: float = 1.0  # giving way to a waiting vehicle of lower id: target this far back (m)
    # giving way to a vehicle of lower id: its prediction's std grows this much per metre it predicts
    # flying (it re-plans every cycle; a still vehicle's stays as sent). 0: no right of way
    give_way_growth: float = 0.2


def neighbour_obstacles(
    vehicle: int,
    neighbours: Sequence[SharedPrediction],
    now_s: float,
    grown_m: float,
    config: NeighbourConfig,
) -> tuple[MovingObstacle, ...]:
    """Every neighbour as vehicle ``vehicle`` avoids it at vehicle time ``now_s``
    (:func:`neighbour_obstacle`), giving way to those of a lower id (the right of way)."""
    return tuple(
        neighbour_obstacle(n, now_s, grown_m, config, give_way=n.vehicle < vehicle) for n in neighbours
    )


def neighbour_obstacle(
    prediction: SharedPrediction,
    now_s: float,
    grown_m: float,
    config: NeighbourConfig,
    give_way: bool = False,
) -> MovingObstacle:
    """The neighbour as a moving obstacle in this vehicle's configuration space at vehicle time
    ``now_s``: a sphere of its radius plus ``grown_m`` (this vehicle's radius and margin), fresh or
    silent as the module docstring says; to ``give_way`` to it, its prediction is taken as less
    certain by ``give_way_growth`` per metre of its predicted travel."""
    age_s = max(0.0, now_s - prediction.time_s)
    silent = age_s > config.silent_after_s
    keep_out_m = min(config.keep_out_growth_mps * age_s, config.keep_out_max_m) if silent else 0.0
    shape = Sphere(np.zeros(3), prediction.radius_m + grown_m + keep_out_m)
    if silent:
        keep_out = (np.array([now_s]), prediction.position_m[None], prediction.cov_m2[:1])
        return MovingObstacle.unchecked(shape, *keep_out)
    var = np.full(len(prediction.times_s), (config.stale_growth_mps * age_s) ** 2)
    if give_way:
        var += (config.give_way_growth * prediction.travel_m) ** 2
    cov = prediction.cov_m2 + var[:, None, None] * np.eye(3)
    return MovingObstacle.unchecked(shape, prediction.time_s + prediction.times_s, prediction.mean_m, cov)


def encountered(
    position_m: Array, heading: Array, neighbours: Sequence[SharedPrediction], encounter_m: float
) -> bool:
    """Whether a neighbour that is not parked (one whose prediction is :attr:`~SharedPrediction.still`
    and that is not ``waiting``: at its goal, a still obstacle to go by, not a vehicle to pass) is
    within ``encounter_m`` of ``position_m`` and ahead of it along the horizontal unit ``heading``."""
    return any(_ahead(position_m, heading, n, encounter_m) for n in neighbours if n.waiting or not n.still)


def gives_way(
    vehicle: int,
    position_m: Array,
    heading: Array,
    neighbours: Sequence[SharedPrediction],
    encounter_m: float,
) -> bool:
    """Whether vehicle ``vehicle`` backs off: a vehicle of lower id within ``encounter_m`` ahead is
    ``waiting`` for its way to clear (a one-lane passage, with this one in it)."""
    return any(
        _ahead(position_m, heading, n, encounter_m) for n in neighbours if n.waiting and n.vehicle < vehicle
    )


def silent_near(
    position_m: Array, neighbours: Sequence[SharedPrediction], now_s: float, config: NeighbourConfig
) -> bool:
    """Whether a neighbour silent at ``now_s`` (older than ``silent_after_s``) was last heard within
    ``encounter_m`` of ``position_m``: then this vehicle does not say it is waiting (that one cannot
    hear it, and the others could back off for ever)."""
    return any(
        now_s - n.time_s > config.silent_after_s
        and np.linalg.norm(n.position_m - position_m) < config.encounter_m
        for n in neighbours
    )


def _ahead(position_m: Array, heading: Array, neighbour: SharedPrediction, within_m: float) -> bool:
    offset = neighbour.position_m - position_m
    return bool(np.linalg.norm(offset) < within_m and float(offset[:2] @ heading) > 0)


def keep_right_lane(vertices: Array, offset_m: float | Array) -> Array:
    """The polyline ``vertices`` (k, 3) shifted ``offset_m`` (one for all, or one per segment
    (k - 1,)) to the right of its horizontal heading, each segment parallel to its own (a vertex
    moves along the bisector of its segments' right normals, by the smaller of their offsets and
    up to twice that at a sharp corner); a vertical segment has no right, and a vertex with neither
    segment horizontal stays."""
    d = np.diff(vertices[:, :2], axis=0)
    length = np.linalg.norm(d, axis=1, keepdims=True)
    right = np.where(length > 1e-9, np.column_stack([d[:, 1], -d[:, 0]]) / np.maximum(length, 1e-9), 0.0)
    before, after = np.vstack([right[:1], right]), np.vstack([right, right[-1:]])  # each vertex's two
    before = np.where(np.linalg.norm(before, axis=1, keepdims=True) > 0, before, after)
    after = np.where(np.linalg.norm(after, axis=1, keepdims=True) > 0, after, before)
    bisector = before + after
    norm = np.linalg.norm(bisector, axis=1, keepdims=True)
    unit = np.where(norm > 1e-9, bisector / np.maximum(norm, 1e-9), 0.0)
    cos_half = np.maximum(np.sum(unit * after, axis=1, keepdims=True), 0.5)
    per_segment = np.broadcast_to(np.asarray(offset_m, dtype=float), (len(d),))
    at_vertex = np.minimum(np.append(per_segment[:1], per_segment), np.append(per_segment, per_segment[-1:]))
    lane = vertices.astype(float).copy()
    lane[:, :2] += at_vertex[:, None] * unit / cos_half
    return lane


def keep_right_path(
    path: GuidingPath, obstacles: ObstacleUnion, offset_m: float, piece_m: float = 0.5, steps: int = 4
) -> GuidingPath:
    """The keep-right lane of the whole of ``path``, narrowed where it would run into the
    configuration-space ``obstacles`` (3-Window's windows): a segment whose shift by ``offset_m``
    stays clear (sampled every 5 cm) keeps it; another is cut into pieces of at most ``piece_m``,
    each shifted by the largest of ``offset_m`` x (steps, ..., 1, 0) / steps that keeps it clear.
    Built once per mission (the path and the walls do not move)."""
    vertices, offsets = [path.vertices[0]], []
    for start, direction, length in zip(path.starts, path.directions, path.lengths):
        flat_m = float(np.linalg.norm(direction[:2]))
        right = np.array([direction[1], -direction[0], 0.0]) / max(flat_m, 1e-9)
        clear = _clear_offset(start, direction, length, right, obstacles, offset_m, steps)
        pieces = 1 if flat_m < 1e-9 or clear == offset_m else int(np.ceil(length / piece_m))
        for k in range(pieces):
            a, b = length * k / pieces, length * (k + 1) / pieces
            if pieces > 1:
                clear = _clear_offset(
                    start + a * direction, direction, b - a, right, obstacles, offset_m, steps
                )
            if k > 0 and clear == offsets[-1]:  # a piece of the same segment and shift: one piece
                vertices[-1] = start + b * direction
                continue
            vertices.append(start + b * direction)
            offsets.append(clear)
    return GuidingPath.of(keep_right_lane(np.array(vertices), np.array(offsets)), 3)


def _clear_offset(
    start: Array,
    direction: Array,
    length: float,
    right: Array,
    obstacles: ObstacleUnion,
    offset_m: float,
    steps: int,
) -> float:
    """The largest of offset_m x (steps, ..., 0) / steps by which the segment, shifted along
    ``right``, stays out of ``obstacles`` (sampled every 5 cm)."""
    along = start + np.linspace(0.0, length, max(2, int(np.ceil(length / 0.05)) + 1))[:, None] * direction
    for offset in offset_m * np.arange(steps, 0, -1) / steps:
        if not len(obstacles) or np.all(obstacles.signed_distance(along + offset * right) > 0.0):
            return float(offset)
    return 0.0


class NeighbourTable:
    """The newest prediction heard from each other vehicle, filled from a Zenoh thread and read by
    the control loop. A payload that does not decode is refused and counted (``rejected``, the
    latest reason in ``last_problem``), never raised; one older than the vehicle's newest is
    ignored; this vehicle's own id is never a neighbour."""

    def __init__(self, vehicle_id: int) -> None:
        self.vehicle_id = vehicle_id
        self._lock = threading.Lock()
        self._latest: dict[int, SharedPrediction] = {}
        self.received = 0
        self.rejected = 0
        self.last_problem: str | None = None

    def offer(self, payload: bytes) -> None:
        try:
            prediction = SharedPrediction.from_json(payload)
        except ValueError as exc:
            with self._lock:
                self.rejected += 1
                self.last_problem = str(exc)
            return
        with self._lock:
            self.received += 1
            held = self._latest.get(prediction.vehicle)
            if prediction.vehicle != self.vehicle_id and (held is None or prediction.time_s >= held.time_s):
                self._latest[prediction.vehicle] = prediction

    def snapshot(self) -> tuple[SharedPrediction, ...]:
        """Every neighbour's newest prediction, by vehicle id."""
        with self._lock:
            return tuple(self._latest[k] for k in sorted(self._latest))
