"""Other vehicles as moving obstacles: the predictions vehicles share, and the rules for using them.

Every cycle each companion publishes its closed-loop prediction toward the target it chose (Eq.
22-24: the mean configuration and its covariance S(t) over the horizon) as a
:class:`SharedPrediction` on ``lqgo/<vehicle-id>/prediction`` (wire form in docs/zenoh.md); in its
camera failsafe, toward the failsafe's target, and once the failsafe has landed it, where it
touched down (:meth:`SharedPrediction.parked`). Every
other companion treats it as a moving sphere of both vehicles' radii whose centre is distributed
N(mean(t), S(t)) (:meth:`Neighbours.obstacles`), so its own chance constraint holds on the relative
Gaussian of the two (the moving-obstacle selection of :mod:`companion.lqg.selector`):

* **fresh** (younger than ``silent_after_s``): the prediction as published, its covariance grown
  by (``stale_growth_mps`` x its age)^2 on every axis (a late prediction is a less certain one),
  the mean held at its last point past the prediction's horizon;
* **silent** (older): a keep-out sphere around the last position heard, its radius growing by
  ``keep_out_growth_mps`` per second of silence up to ``keep_out_max_m`` more: a vehicle that
  stopped talking may still be flying.

Three rules share the avoidance between vehicles (docs/how-it-works.md, "Many vehicles"):

* **keep right** (:func:`keep_right_lane`, :meth:`Neighbours.encountered`): while another vehicle
  is within ``encounter_m`` ahead, a vehicle selects along its guiding path shifted
  ``keep_right_m`` to its right (horizontally). Two vehicles facing each other both move to their
  own right, so they pass left side to left side instead of both swerving the same way or
  stopping nose to nose.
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
  (:meth:`Neighbours.yielding_to`, ``back_off_m``), no further back than the top of its take-off,
  until the other has passed it. One that cannot back off (boxed in: a wall or another vehicle
  behind it) stays waiting where it is; once one of higher id ahead has been waiting and still for
  ``boxed_in_s`` while this one waits too (:meth:`Neighbours.still_waiting`), this one backs off
  for it instead, until it has passed; and the one boxed in (itself held for ``boxed_in_s`` with
  no room behind) no longer backs off for those of lower id that go back, away from it
  (:meth:`Neighbours.going_back`: they make room), while they do. So the lock-up of two vehicles
  face to face in a window, the one that should give way having no room to, is broken by the one
  that has room.

With no safe target and a vehicle within ``evade_m`` of touching, the controller flies up to
``evade_m`` straight away from it (:meth:`Neighbours.away`); at its goal a vehicle does none of
this: it stays parked, and the others go by it.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from companion.geometry import MovingSpheres, ObstacleUnion
from companion.jsonsafe import dumps
from companion.lqg import GuidingPath

Array = NDArray[np.float64]

PREDICTION_VERSION = 1
MAX_PREDICTION_POINTS = 200
MAX_PREDICTION_BYTES = 64_000
# every number of a prediction bounded, so no kernel's arithmetic can overflow on one (a mean of 1e200
# passes a finite check, and (1e200 - x) ** 2 does not): positions within this of the origin (m),
# variances under this (m^2), a horizon at most this long (s)
MAX_POSITION_M = 1e4
MAX_VARIANCE_M2 = 1e4
MAX_HORIZON_S = 60.0
_EYE3 = np.eye(3)
LANE_SAMPLE_M = 0.05  # keep_right_path tries a shifted segment at points this far apart
VERTICAL_FLAT = 1e-6  # a segment with less horizontal length than this per metre is vertical (no heading)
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
    # worked out when the prediction is made or decoded (on the daemon's Zenoh thread), not in the
    # control loop: how far each predicted mean is from the first, the estimate (k,) (m), and
    # whether it stays within STILL_M of it (a vehicle hovering at its goal or waiting: it means
    # to go nowhere)
    travel_m: Array = field(init=False, repr=False, compare=False)
    still: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        travel_m = np.linalg.norm(self.mean_m - self.mean_m[0], axis=1)
        object.__setattr__(self, "travel_m", travel_m)
        object.__setattr__(self, "still", bool(travel_m.max() < STILL_M))

    @classmethod
    def parked(
        cls, vehicle: int, time_s: float, radius_m: float, position_m: Array, cov_m2: Array
    ) -> "SharedPrediction":
        """A vehicle that stays where it is (on the floor, where its failsafe landed it): one point,
        its position ``position_m`` (3,) and covariance ``cov_m2`` (3, 3), held for every time after
        ``time_s`` (the receivers hold a prediction's last point past its horizon)."""
        return cls(vehicle, float(time_s), float(radius_m), np.zeros(1), position_m[None], cov_m2[None])

    @property
    def position_m(self) -> Array:
        """The estimate's position when the prediction was made."""
        return self.mean_m[0]

    @property
    def travel_xy_m(self) -> Array:
        """The predicted horizontal travel over the horizon (2,) (m)."""
        return self.mean_m[-1, :2] - self.mean_m[0, :2]

    def silent_at(self, now_s: float, config: NeighbourConfig) -> bool:
        """Whether the sender is silent at vehicle time ``now_s``: this, its newest prediction, older
        than ``silent_after_s``."""
        return now_s - self.time_s > config.silent_after_s

    def to_json(self) -> bytes:
        """The compact wire form (docs/zenoh.md): positions to the millimetre, covariances as their
        six upper-triangle entries."""
        return dumps(
            {
                "version": PREDICTION_VERSION,
                "vehicle": self.vehicle,
                "time_s": round(float(self.time_s), 4),
                "radius_m": round(float(self.radius_m), 4),
                "times_s": np.round(self.times_s, 4),
                "mean_m": np.round(self.mean_m, 3),
                "cov_m2": np.round(self.cov_m2[:, _UPPER[0], _UPPER[1]], 7),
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
        if times[-1] > MAX_HORIZON_S:
            raise ValueError(f"prediction times_s must end within {MAX_HORIZON_S:g} s")
        mean = _array(data, "mean_m", (k, 3))
        upper = _array(data, "cov_m2", (k, 6))
        if np.any(np.abs(mean) > MAX_POSITION_M) or np.any(np.abs(upper) > MAX_VARIANCE_M2):
            raise ValueError(
                f"prediction mean_m or cov_m2 out of bounds ({MAX_POSITION_M:g} m, {MAX_VARIANCE_M2:g} m^2)"
            )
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
    # A prediction stamped further than this from the receiver's own clock (s) is refused: a sender
    # that claims to be far in the future must not make every later real prediction "older"
    clock_window_s: float = 5.0
    # older than this (s), a neighbour is forgotten: its keep-out has stood a minute at full size
    forget_after_s: float = 60.0
    keep_out_growth_mps: float = 1.0  # the keep-out sphere's radius grows this much per second...
    keep_out_max_m: float = 3.0  # ...up to this much
    encounter_m: float = 3.0  # another vehicle this near ahead: keep right
    keep_right_m: float = 0.6  # the lane's offset to the right of the guiding path (m)
    keep_right_hold_s: float = 1.5  # stay in the lane this long after the last encounter
    # a vehicle whose target is less than this ahead of it along its path, with another near, waits
    wait_m: float = 0.3
    back_off_m: float = 1.0  # giving way to a waiting vehicle of lower id: target this far back (m)
    # a vehicle of higher id ahead, waiting and still this long (s, by its predictions' stamps) while
    # this one waits: it cannot back off (boxed in), and this one backs off for it instead
    boxed_in_s: float = 2.0
    # with no safe target and vehicles near: a target up to this far straight away from them (m)
    evade_m: float = 0.5
    # giving way to a vehicle of lower id: its prediction's std grows this much per metre it predicts
    # flying (it re-plans every cycle; a still vehicle's stays as sent). 0: no right of way
    give_way_growth: float = 0.2


@dataclass(frozen=True)
class Neighbours:
    """One cycle's neighbours (a :meth:`NeighbourTable.snapshot`). The rules ask a few questions of
    each (where it is, whether it waits): plain Python over a handful of vehicles, cheaper here than
    numpy calls at several microseconds apiece; their predictions are stacked into arrays once, for
    the selector (:meth:`obstacles`)."""

    predictions: tuple[SharedPrediction, ...]

    @classmethod
    def of(cls, predictions: Sequence[SharedPrediction]) -> "Neighbours":
        return predictions if isinstance(predictions, Neighbours) else cls(tuple(predictions))

    def __len__(self) -> int:
        return len(self.predictions)

    def obstacles(
        self, vehicle: int, now_s: float, grown_m: float, config: NeighbourConfig
    ) -> tuple[MovingSpheres, ...]:
        """Every neighbour as vehicle ``vehicle`` avoids it at vehicle time ``now_s``: a sphere of
        its radius plus ``grown_m`` (this vehicle's radius and margin), fresh or silent as the
        module docstring says, and, giving way to one of a lower id (the right of way), its
        prediction taken as less certain by ``give_way_growth`` per metre of its predicted travel.
        One stack per knot count, and one of the silent ones."""
        fresh: dict[int, list[SharedPrediction]] = {}
        silent: list[SharedPrediction] = []
        for p in self.predictions:
            (silent if p.silent_at(now_s, config) else fresh.setdefault(len(p.times_s), [])).append(p)
        stacks = [_fresh_spheres(group, vehicle, now_s, grown_m, config) for group in fresh.values()]
        if silent:
            stacks.append(_keep_out_spheres(silent, now_s, grown_m, config))
        return tuple(stacks)

    def encountered(self, position_m: Array, heading: Array, encounter_m: float) -> bool:
        """Whether a neighbour that is not parked (its prediction :attr:`~SharedPrediction.still`
        and not ``waiting``: at its goal, an obstacle to go by) is within ``encounter_m`` of
        ``position_m`` and ahead of it along the horizontal unit ``heading``: keep right."""
        ahead = self._ahead(position_m, heading, encounter_m)
        return any(a and (p.waiting or not p.still) for p, a in zip(self.predictions, ahead))

    def yielding_to(
        self,
        vehicle: int,
        position_m: Array,
        heading: Array,
        now_s: float,
        config: NeighbourConfig,
        held: frozenset[int] = frozenset(),
        boxed_in: frozenset[int] = frozenset(),
        making_room: frozenset[int] = frozenset(),
    ) -> frozenset[int]:
        """The vehicles vehicle ``vehicle`` backs off for, of those not silent within ``encounter_m``
        ahead: those of lower id ``waiting`` for their way to clear (a one-lane passage, with this
        one in it), but for those ``making_room`` for it (:meth:`going_back`); those of higher id
        in ``boxed_in`` (waiting and still for ``boxed_in_s`` while this one waits: they cannot
        back off); and those backed off for already (``held``: the cycle before's) still coming on
        toward it (predicted to travel more than ``STILL_M`` against ``heading``). So it backs off
        until they have passed, not only until they move again."""
        ahead = self._ahead(position_m, heading, config.encounter_m)
        out = []
        for p, a in zip(self.predictions, ahead):
            if not a or p.vehicle == vehicle or p.silent_at(now_s, config):
                continue
            lower = p.vehicle < vehicle
            waits_for_it = (p.waiting and p.vehicle not in making_room) if lower else p.vehicle in boxed_in
            if waits_for_it or (p.vehicle in held and float(p.travel_xy_m @ heading) < -STILL_M):
                out.append(p.vehicle)
        return frozenset(out)

    def going_back(
        self, vehicle: int, position_m: Array, heading: Array, now_s: float, config: NeighbourConfig
    ) -> frozenset[int]:
        """Those of lower id than ``vehicle``, not silent, within ``encounter_m`` ahead, ``waiting``
        and predicted to travel more than ``STILL_M`` along ``heading``: going back, away from this
        vehicle (making room for it)."""
        ahead = self._ahead(position_m, heading, config.encounter_m)
        return frozenset(
            p.vehicle
            for p, a in zip(self.predictions, ahead)
            if a and p.vehicle < vehicle and p.waiting and not p.silent_at(now_s, config)
            if float(p.travel_xy_m @ heading) > STILL_M
        )

    def still_waiting(self, since: dict[int, float]) -> dict[int, float]:
        """The neighbours ``waiting`` and :attr:`~SharedPrediction.still` (held short of their way,
        going neither on nor back), each with the stamp of its first prediction so in a row (from
        ``since``, the cycle before's answer, or this one's): how long one has been stuck, by its
        own clock."""
        return {p.vehicle: since.get(p.vehicle, p.time_s) for p in self.predictions if p.waiting and p.still}

    def boxed_in(self, vehicle: int, since: dict[int, float], config: NeighbourConfig) -> frozenset[int]:
        """Of the neighbours in ``since`` (:meth:`still_waiting`), those of higher id than ``vehicle``
        stuck for ``boxed_in_s`` or longer by their newest prediction's stamp."""
        return frozenset(
            p.vehicle
            for p in self.predictions
            if p.vehicle > vehicle and p.vehicle in since and p.time_s - since[p.vehicle] >= config.boxed_in_s
        )

    def silent_near(self, position_m: Array, now_s: float, config: NeighbourConfig) -> bool:
        """Whether a neighbour silent at ``now_s`` (older than ``silent_after_s``) was last heard within
        ``encounter_m`` of ``position_m``: then this vehicle does not say it is waiting (that one cannot
        hear it, and the others could back off for ever)."""
        here = position_m.tolist()
        return any(
            p.silent_at(now_s, config) and _squared(xyz, here) < config.encounter_m**2
            for p, xyz in zip(self.predictions, self._positions)
        )

    def away(self, position_m: Array, within_m: float) -> Array | None:
        """The horizontal unit direction away from the neighbours whose spheres come within
        ``within_m`` of ``position_m`` (each one's push 1 / distance, the nearest the strongest),
        or None if none is that near (or they push evenly from all sides)."""
        here = position_m.tolist()
        push_x = push_y = 0.0
        for p, xyz in zip(self.predictions, self._positions):
            dx, dy = here[0] - xyz[0], here[1] - xyz[1]
            flat = dx * dx + dy * dy
            if flat > 1e-12 and _squared(xyz, here) < (within_m + p.radius_m) ** 2:
                push_x, push_y = push_x + dx / flat, push_y + dy / flat
        norm = math.hypot(push_x, push_y)
        return np.array([push_x, push_y]) / norm if norm > 1e-9 else None

    def _ahead(self, position_m: Array, heading: Array, within_m: float) -> list[bool]:
        """Which neighbours are within ``within_m`` of ``position_m`` and ahead along ``heading``
        (worked out once per cycle: the rules ask with the same arguments)."""
        key = (position_m.tobytes(), heading.tobytes(), within_m)
        if key not in self._asked:
            here, (hx, hy) = position_m.tolist(), heading.tolist()
            self._asked[key] = [
                (xyz[0] - here[0]) * hx + (xyz[1] - here[1]) * hy > 0 and _squared(xyz, here) < within_m**2
                for xyz in self._positions
            ]
        return self._asked[key]

    @cached_property
    def _positions(self) -> list[list[float]]:
        """Where each was at its prediction's time, as Python floats (x, y, z)."""
        return [p.position_m.tolist() for p in self.predictions]

    @cached_property
    def _asked(self) -> dict[tuple[bytes, bytes, float], list[bool]]:
        return {}


def _squared(a: Sequence[float], b: Sequence[float]) -> float:
    """The squared distance between two points (x, y, z)."""
    return (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2


def _fresh_spheres(
    P: list[SharedPrediction], vehicle: int, now_s: float, grown_m: float, config: NeighbourConfig
) -> MovingSpheres:
    """Fresh predictions with as many knots as each other, stacked: their covariances grown by
    (``stale_growth_mps`` x age)^2, and by (``give_way_growth`` x travel)^2 for those of lower id
    than ``vehicle``."""
    stale = np.array([(config.stale_growth_mps * max(0.0, now_s - p.time_s)) ** 2 for p in P])
    give_way = np.array([config.give_way_growth**2 if p.vehicle < vehicle else 0.0 for p in P])
    var = stale[:, None] + give_way[:, None] * np.array([p.travel_m for p in P]) ** 2  # (g, k)
    cov = np.array([p.cov_m2 for p in P]) + var[..., None, None] * _EYE3
    times = np.array([p.time_s for p in P])[:, None] + np.array([p.times_s for p in P])
    radius = np.array([p.radius_m + grown_m for p in P])
    return MovingSpheres.unchecked(radius, times, np.array([p.mean_m for p in P]), cov)


def _keep_out_spheres(
    P: list[SharedPrediction], now_s: float, grown_m: float, config: NeighbourConfig
) -> MovingSpheres:
    """Silent neighbours: keep-out spheres around where each was last heard of, from ``now_s`` on,
    grown by ``keep_out_growth_mps`` per second of silence up to ``keep_out_max_m``."""
    grown = [min(config.keep_out_growth_mps * (now_s - p.time_s), config.keep_out_max_m) for p in P]
    radius = np.array([p.radius_m + grown_m + g for p, g in zip(P, grown)])
    at = (
        np.full((len(P), 1), now_s),
        np.array([p.mean_m[:1] for p in P]),
        np.array([p.cov_m2[:1] for p in P]),
    )
    return MovingSpheres.unchecked(radius, *at)


def flat_headings(path: GuidingPath) -> Array:
    """Each segment's horizontal unit heading (m, 2), or, for a vertical one (a take-off), that of
    the next segment that has one: what "ahead" means for the rules between vehicles anywhere on
    the path; zero where no segment from there on has one."""
    flat = path.directions[:, :2]
    norm, horizontal = _horizontal(path)
    heading = np.zeros_like(flat)
    following = np.zeros(2)
    for j in range(len(flat) - 1, -1, -1):
        following = flat[j] / norm[j] if horizontal[j] else following
        heading[j] = following
    return heading


def cruise_start_m(path: GuidingPath, lane: GuidingPath | None = None) -> float:
    """The arc length where ``path``'s first segment with a horizontal heading begins (the top of
    the take-off; 0 if none has one): a vehicle backing off goes no further back than this. With
    ``lane`` (``path``'s :func:`keep_right_path`), the same vertex's arc length along the lane: the
    lane keeps each of the take-off's vertical segments as one segment of its own, its top shifted
    right with the lane, so the lane's take-off slants (it has a horizontal heading of its own, and
    the lane's first such segment begins on the floor)."""
    flat = np.flatnonzero(_horizontal(path)[1])
    return float((path if lane is None else lane).offsets[flat[0]]) if flat.size else 0.0


def _horizontal(path: GuidingPath) -> tuple[Array, NDArray[np.bool_]]:
    """Each segment's horizontal length per metre along it (m,), and whether it has a horizontal
    heading at all (not a vertical take-off or landing)."""
    norm = np.linalg.norm(path.directions[:, :2], axis=1)
    return norm, norm > VERTICAL_FLAT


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
    stays clear (sampled every ``LANE_SAMPLE_M``) keeps it; another is cut into pieces of at most ``piece_m``,
    each shifted by the largest of ``offset_m`` x (steps, ..., 1, 0) / steps that keeps it clear; a
    vertical one (a take-off) stays one segment (:func:`cruise_start_m` counts on it). Built once
    per mission (the path and the walls do not move)."""
    vertices, offsets = [path.vertices[0]], []
    for start, direction, length in zip(path.starts, path.directions, path.lengths):
        flat_m = float(np.linalg.norm(direction[:2]))
        right = np.array([direction[1], -direction[0], 0.0]) / max(flat_m, 1e-9)
        clear = _clear_offset(start, direction, length, right, obstacles, offset_m, steps)
        pieces = 1 if flat_m <= VERTICAL_FLAT or clear == offset_m else int(np.ceil(length / piece_m))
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


def keep_right_evaluations(path_length_m: float, segments: int, obstacles: int, steps: int = 4) -> int:
    """An upper bound on the point-to-obstacle distances :func:`keep_right_path` computes: every
    segment sampled every ``LANE_SAMPLE_M`` (2 points at least) at up to ``steps`` shifts, once
    whole and once more in pieces, against every obstacle."""
    samples = path_length_m / LANE_SAMPLE_M + 3 * segments
    return int(np.ceil(2 * samples * steps * obstacles))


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
    ``right``, stays out of ``obstacles`` (sampled every ``LANE_SAMPLE_M``)."""
    samples = max(2, int(np.ceil(length / LANE_SAMPLE_M)) + 1)
    along = start + np.linspace(0.0, length, samples)[:, None] * direction
    for offset in offset_m * np.arange(steps, 0, -1) / steps:
        if not len(obstacles) or np.all(obstacles.signed_distance(along + offset * right) > 0.0):
            return float(offset)
    return 0.0


class NeighbourTable:
    """The newest prediction heard from each other vehicle, filled from a Zenoh thread and read by
    the control loop. A payload that does not decode is refused and counted (``rejected``, the
    latest reason in ``last_problem``), never raised; one older than the vehicle's newest is
    ignored; this vehicle's own id is never a neighbour."""

    def __init__(self, vehicle_id: int, config: NeighbourConfig = NeighbourConfig()) -> None:
        self.vehicle_id = vehicle_id
        self.config = config
        self._lock = threading.Lock()
        self._latest: dict[int, SharedPrediction] = {}
        self._now_s: float | None = None  # the receiver's vehicle time, from its last snapshot
        self.received = 0
        self.rejected = 0
        self.last_problem: str | None = None

    def offer(self, payload: bytes, sender: int | None = None) -> None:
        """Take a prediction published on vehicle ``sender``'s key (None: not known, in tests). It
        is refused (counted, the reason kept, never raised) if it does not decode, names another
        vehicle than its key, or is stamped further than ``clock_window_s`` from this vehicle's
        clock; one older than the neighbour's newest is ignored, unless it is older by more than the
        window: the sender restarted (its clock went back), and its new predictions count."""
        try:
            prediction = SharedPrediction.from_json(payload)
            self._check(prediction, sender)
        except ValueError as exc:
            with self._lock:
                self.rejected += 1
                self.last_problem = str(exc)
            return
        with self._lock:
            self.received += 1
            held = self._latest.get(prediction.vehicle)
            restarted = held is not None and prediction.time_s < held.time_s - self.config.clock_window_s
            if held is None or prediction.time_s >= held.time_s or restarted:
                self._latest[prediction.vehicle] = prediction

    def _check(self, prediction: SharedPrediction, sender: int | None) -> None:
        if sender is not None and prediction.vehicle != sender:
            raise ValueError(f"prediction of vehicle {prediction.vehicle} on vehicle {sender}'s key")
        if prediction.vehicle == self.vehicle_id:
            raise ValueError(f"prediction claims to be this vehicle ({self.vehicle_id})")
        now_s = self._now_s
        if now_s is not None and abs(prediction.time_s - now_s) > self.config.clock_window_s:
            raise ValueError(
                f"prediction of vehicle {prediction.vehicle} stamped {prediction.time_s:.3g} s, this "
                f"vehicle's clock is {now_s:.3f} s (window {self.config.clock_window_s:g} s)"
            )

    def snapshot(self, now_s: float | None = None) -> tuple[SharedPrediction, ...]:
        """Every neighbour's newest prediction, by vehicle id; with the receiver's vehicle time
        ``now_s``, those silent for ``forget_after_s`` are forgotten (and the clock is kept, for
        checking what is offered next)."""
        with self._lock:
            if now_s is not None:
                self._now_s = now_s
                forget = [k for k, p in self._latest.items() if now_s - p.time_s > self.config.forget_after_s]
                for k in forget:
                    del self._latest[k]
            return tuple(self._latest[k] for k in sorted(self._latest))
