"""Configuration-space obstacles: spheres/discs, boxes (axis-aligned or rotated), unions.

Every obstacle here lives in the robot's configuration space C (2-D or 3-D, by the length of
its coordinates): the robot's radius has already been added (see :func:`inflate`). A box is
the intersection of 2c half-spaces ``n_i . x <= b_i`` (outward unit normals), which is the form
the LQG-Obstacle selector works with (Eq. 25 with per-face support offsets).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _vector(value: ArrayLike, name: str) -> Array:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size not in (2, 3):
        raise ValueError(f"{name} must have 2 or 3 coordinates, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return v


@dataclass(frozen=True)
class Sphere:
    """A ball (3-D) or disc (2-D) with ``center`` (m) and ``radius`` (m)."""

    center: Array
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _vector(self.center, "Sphere.center"))
        r = float(self.radius)
        if not np.isfinite(r) or r <= 0:
            raise ValueError(f"Sphere.radius must be finite and > 0, got {self.radius}")
        object.__setattr__(self, "radius", r)

    @property
    def dim(self) -> int:
        return self.center.size

    def signed_distance(self, points: ArrayLike) -> Array:
        """Distance (m) from each point to the surface; negative inside."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        return np.linalg.norm(p - self.center, axis=1) - self.radius

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        return self.signed_distance(points) < 0.0

    def bounds(self) -> tuple[Array, Array]:
        """Axis-aligned bounding box (lo, hi)."""
        return self.center - self.radius, self.center + self.radius

    def inflated(self, margin: float) -> "Sphere":
        return Sphere(self.center, self.radius + margin)


@dataclass(frozen=True)
class Box:
    """A box with corners ``lo``, ``hi`` in its own frame, rotated by ``rotation`` about its centre.

    ``rotation`` is a proper c x c rotation matrix (None for axis-aligned). A point x is inside
    when ``lo <= R^T (x - m) + m <= hi`` with m the centre.
    """

    lo: Array
    hi: Array
    rotation: Array | None = field(default=None)

    def __post_init__(self) -> None:
        lo, hi = _vector(self.lo, "Box.lo"), _vector(self.hi, "Box.hi")
        if lo.size != hi.size:
            raise ValueError(f"Box.lo and Box.hi differ in length ({lo.size} vs {hi.size})")
        if np.any(lo >= hi):
            raise ValueError(f"Box needs lo < hi on every axis, got lo={lo.tolist()} hi={hi.tolist()}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        if self.rotation is not None:
            R = np.asarray(self.rotation, dtype=float)
            if R.shape != (lo.size, lo.size):
                raise ValueError(f"Box.rotation must be {lo.size}x{lo.size}, got {R.shape}")
            if not np.allclose(R @ R.T, np.eye(lo.size), atol=1e-9) or np.linalg.det(R) < 0:
                raise ValueError("Box.rotation must be a proper rotation matrix")
            object.__setattr__(self, "rotation", R)

    @property
    def dim(self) -> int:
        return self.lo.size

    @property
    def center(self) -> Array:
        return 0.5 * (self.lo + self.hi)

    @property
    def R(self) -> Array:
        return np.eye(self.dim) if self.rotation is None else self.rotation

    def halfspaces(self) -> tuple[Array, Array]:
        """Outward unit normals (2c, c) and offsets (2c,): inside iff all ``n_i . x < b_i``."""
        R, m = self.R, self.center
        half = 0.5 * (self.hi - self.lo)
        normals = np.concatenate([R.T, -R.T])  # rows: +axis_j, then -axis_j, in world frame
        offsets = np.concatenate([normals[: self.dim] @ m + half, normals[self.dim :] @ m + half])
        return normals, offsets

    def signed_distance(self, points: ArrayLike) -> Array:
        """Euclidean distance (m) from each point to the box surface; negative inside."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        local = (p - self.center) @ self.R  # coordinates along the box axes
        q = np.abs(local) - 0.5 * (self.hi - self.lo)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        return outside + inside

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        return self.signed_distance(points) < 0.0

    def bounds(self) -> tuple[Array, Array]:
        """Axis-aligned bounding box (lo, hi) of the (possibly rotated) box."""
        half = 0.5 * (self.hi - self.lo)
        extent = np.abs(self.R) @ half
        return self.center - extent, self.center + extent

    def inflated(self, margin: float) -> "Box":
        """The box grown by ``margin`` on every face: a superset of the box (+) ball(margin)."""
        return Box(self.lo - margin, self.hi + margin, self.rotation)


Obstacle = Union[Sphere, Box]


@dataclass(frozen=True)
class ObstacleUnion:
    """A union of spheres and boxes of one dimension, packed into arrays for vectorized tests.

    ``box_normals`` (nb, 2c, c), ``box_offsets`` (nb, 2c), ``sphere_centers`` (ns, c),
    ``sphere_radii`` (ns,).
    """

    obstacles: tuple[Obstacle, ...]
    dim: int
    box_normals: Array
    box_offsets: Array
    sphere_centers: Array
    sphere_radii: Array

    @classmethod
    def of(cls, obstacles: "Iterable[Obstacle] | ObstacleUnion", dim: int | None = None) -> "ObstacleUnion":
        if isinstance(obstacles, ObstacleUnion):
            return obstacles
        obs = tuple(obstacles)
        for i, o in enumerate(obs):
            if not isinstance(o, (Sphere, Box)):
                raise ValueError(f"obstacles[{i}] must be a Sphere or Box, got {type(o).__name__}")
        dims = {o.dim for o in obs}
        if dim is None:
            if len(dims) > 1:
                raise ValueError(f"obstacles mix dimensions {sorted(dims)}")
            dim = dims.pop() if dims else 3
        elif dims - {dim}:
            raise ValueError(f"obstacles must all be {dim}-D, got dimensions {sorted(dims)}")
        boxes = [o for o in obs if isinstance(o, Box)]
        spheres = [o for o in obs if isinstance(o, Sphere)]
        hs = [b.halfspaces() for b in boxes]
        return cls(
            obstacles=obs,
            dim=dim,
            box_normals=np.array([h[0] for h in hs]).reshape(len(boxes), 2 * dim, dim),
            box_offsets=np.array([h[1] for h in hs]).reshape(len(boxes), 2 * dim),
            sphere_centers=np.array([s.center for s in spheres]).reshape(len(spheres), dim),
            sphere_radii=np.array([s.radius for s in spheres]).reshape(len(spheres)),
        )

    def __len__(self) -> int:
        return len(self.obstacles)

    def signed_distance(self, points: ArrayLike) -> Array:
        """Distance (m) from each point to the nearest obstacle surface (negative inside one)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if not self.obstacles:
            return np.full(len(p), np.inf)
        return np.min([o.signed_distance(p) for o in self.obstacles], axis=0)

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        return self.signed_distance(points) < 0.0


def vehicle_radius_m(world_radius_m: float, airframe_radius_m: float) -> float:
    """The vehicle's sphere for planning and the collision truth: the larger of the world's
    ``robot_radius_m`` and the airframe's (docs/airframes.md)."""
    return max(float(world_radius_m), float(airframe_radius_m))


def inflate(obstacles: Sequence[Obstacle], robot_radius: float) -> list[Obstacle]:
    """Workspace obstacles to configuration-space obstacles for a spherical robot.

    Spheres grow exactly; boxes grow by the radius on every face, a conservative superset of
    the exact Minkowski sum (which has rounded edges).
    """
    if robot_radius < 0 or not np.isfinite(robot_radius):
        raise ValueError(f"robot_radius must be finite and >= 0, got {robot_radius}")
    return [o.inflated(robot_radius) if robot_radius > 0 else o for o in obstacles]


def interpolated(knots: Array, mean: Array, cov: Array, times_s: ArrayLike) -> tuple[Array, Array]:
    """Piecewise-linear values of g trajectories with k knots each, ``knots`` (g, k) rising, means
    (g, k, c) and covariances (g, k, c, c), at ``times_s`` (T,): (g, T, c) and (g, T, c, c), held at
    the end values outside the knots (one knot: constant). All g at once (a fleet's neighbours),
    in a fixed handful of numpy calls whatever g and k (each costs microseconds here)."""
    t = np.asarray(times_s, dtype=float).reshape(-1)
    g, k = knots.shape
    c = mean.shape[-1]
    if k == 1:
        return np.repeat(mean, len(t), axis=1), np.repeat(cov, len(t), axis=1)
    order = np.argsort(t, kind="stable") if np.any(t[1:] < t[:-1]) else None
    if order is not None:  # the count below needs the times rising
        t = t[order]
    T = len(t)
    # each trajectory's segment at each time: the knots at or before it, less one (0 to k - 2)
    first = np.searchsorted(t, knots, side="left")  # (g, k): the first time at or after each knot
    counts = np.bincount((np.arange(g)[:, None] * (T + 1) + first).reshape(-1), minlength=g * (T + 1))
    j = np.minimum(np.maximum(np.cumsum(counts.reshape(g, T + 1), axis=1)[:, :T] - 1, 0), k - 2)
    idx = np.arange(g)[:, None] * k + j  # (g, T) into the knots, flattened
    tc = np.minimum(np.maximum(t[None], knots[:, :1]), knots[:, -1:])  # (g, T), held at the ends
    flat_knots = knots.reshape(-1)
    t0 = np.take(flat_knots, idx)
    w = ((tc - t0) / (np.take(flat_knots, idx + 1) - t0))[..., None]
    both = np.concatenate([mean, cov.reshape(g, k, c * c)], axis=2).reshape(g * k, -1)  # one for the two
    lo = np.take(both, idx, axis=0)
    out = lo + w * (np.take(both, idx + 1, axis=0) - lo)
    if order is not None:
        out = out[:, np.argsort(order)]
    return out[..., :c], out[..., c:].reshape(g, T, c, c)


def _check_knots(t: Array, m: Array, S: Array, c: int, what: str) -> None:
    """ValueError unless knots ``t`` (n, k) rise and are finite with (n, k, c) means and positive
    semi-definite (n, k, c, c) covariances."""
    n, k = t.shape
    if k == 0 or m.shape != (n, k, c) or S.shape != (n, k, c, c):
        raise ValueError(
            f"{what} needs k knots with (k, {c}) translations and (k, {c}, {c}) "
            f"covariances; got {t.shape[1:]}, {m.shape[1:]} and {S.shape[1:]}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(m)) and np.all(np.isfinite(S))):
        raise ValueError(f"{what}'s knots must be finite")
    if np.any(np.diff(t, axis=1) <= 0):
        raise ValueError(f"{what}'s knot times must increase, got {(t[0] if n == 1 else t).tolist()}")
    if np.any(np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, -1, -2)))[..., 0] < -1e-12):
        raise ValueError(f"{what}'s covariances must be positive semi-definite")


@dataclass(frozen=True)
class MovingObstacle:
    """A sphere or box translated along a trajectory, its position uncertain (Gaussian).

    At time t (s, on the clock the caller states, e.g. vehicle time) the obstacle is ``shape``
    moved by the mean translation m(t) (m), the translation itself distributed N(m(t), Sigma(t))
    (m^2). m and Sigma are given at the knots ``times_s`` (k,) as ``translation_m`` (k, c) and
    ``cov_m2`` (k, c, c): linear between knots and held at the end values outside them (a single
    knot: constant). ``shape`` is configuration-space geometry like every obstacle here (the robot
    radius added); centred at the origin, the translation is the obstacle's centre.
    """

    shape: Obstacle
    times_s: Array
    translation_m: Array
    cov_m2: Array

    def __post_init__(self) -> None:
        if not isinstance(self.shape, (Sphere, Box)):
            raise ValueError(f"MovingObstacle.shape must be a Sphere or Box, got {type(self.shape).__name__}")
        c = self.shape.dim
        t = np.asarray(self.times_s, dtype=float).reshape(-1)
        m = np.asarray(self.translation_m, dtype=float).reshape(len(t), -1)
        S = np.asarray(self.cov_m2, dtype=float)
        _check_knots(t[None], m[None], S[None], c, "a moving obstacle")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "translation_m", m)
        object.__setattr__(self, "cov_m2", S)

    @classmethod
    def isotropic(cls, shape: Obstacle, knots: ArrayLike, position_std_m: float = 0.0) -> "MovingObstacle":
        """``shape`` along the piecewise-linear ``knots`` [[t, x, y, z], ...], its position
        uncertain by ``position_std_m`` (m) along every axis at every time."""
        K = np.asarray(knots, dtype=float)
        if K.ndim != 2 or K.shape[1] != shape.dim + 1:
            axes = "x, y, z" if shape.dim == 3 else "x, y"
            raise ValueError(f"knots must be rows [t, {axes}], got an array of shape {K.shape}")
        cov = np.broadcast_to(float(position_std_m) ** 2 * np.eye(shape.dim), (len(K), shape.dim, shape.dim))
        return cls(shape, K[:, 0], K[:, 1:], cov)

    @property
    def dim(self) -> int:
        return self.shape.dim

    @classmethod
    def unchecked(
        cls, shape: Obstacle, times_s: Array, translation_m: Array, cov_m2: Array
    ) -> "MovingObstacle":
        """One built from arrays already checked (float, finite, shaped, times rising, covariances
        positive semi-definite: a decoded shared prediction), without checking them again (the
        control cycle builds one per neighbour)."""
        obstacle = object.__new__(cls)
        fields = {"shape": shape, "times_s": times_s, "translation_m": translation_m, "cov_m2": cov_m2}
        for name, value in fields.items():
            object.__setattr__(obstacle, name, value)
        return obstacle

    def at(self, times_s: ArrayLike) -> tuple[Array, Array]:
        """The mean translations (T, c) and their covariances (T, c, c) at ``times_s`` (T,)."""
        mean, cov = interpolated(self.times_s[None], self.translation_m[None], self.cov_m2[None], times_s)
        return mean[0], cov[0]

    def placed(self, time_s: float) -> Obstacle:
        """The obstacle at its mean position at ``time_s``."""
        shift = self.at([time_s])[0][0]
        if isinstance(self.shape, Sphere):
            return Sphere(self.shape.center + shift, self.shape.radius)
        return Box(self.shape.lo + shift, self.shape.hi + shift, self.shape.rotation)

    def inflated(self, margin: float) -> "MovingObstacle":
        return MovingObstacle(self.shape.inflated(margin), self.times_s, self.translation_m, self.cov_m2)


@dataclass(frozen=True)
class MovingSpheres:
    """n spheres on trajectories of k knots each, stacked (a fleet's neighbours: one set of arrays
    for them all, not one :class:`MovingObstacle` each). Sphere j, of radius ``radius_m[j]``, is
    centred at N(m_j(t), Sigma_j(t)) at time t (s, on the caller's clock), m_j and Sigma_j given at
    the knots ``times_s[j]`` (n, k) as ``center_m`` (n, k, c) and ``cov_m2`` (n, k, c, c), linear
    between them and held outside (as :class:`MovingObstacle`). Configuration space: the robot
    radius is in ``radius_m``."""

    radius_m: Array
    times_s: Array
    center_m: Array
    cov_m2: Array

    def __post_init__(self) -> None:
        r = np.array(self.radius_m, dtype=float).reshape(-1)  # a writable copy (the compiled selection)
        t = np.asarray(self.times_s, dtype=float).reshape(len(r), -1)
        m, S = np.asarray(self.center_m, dtype=float), np.asarray(self.cov_m2, dtype=float)
        if m.ndim != 3 or m.shape[-1] not in (2, 3):
            raise ValueError(f"moving spheres' center_m must be (n, k, 2 or 3), got {m.shape}")
        if not (np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValueError("moving spheres' radii must be finite and > 0")
        _check_knots(t, m, S, m.shape[-1], "a moving sphere")
        for name, value in (("radius_m", r), ("times_s", t), ("center_m", m), ("cov_m2", S)):
            object.__setattr__(self, name, value)

    @classmethod
    def unchecked(cls, radius_m: Array, times_s: Array, center_m: Array, cov_m2: Array) -> "MovingSpheres":
        """Spheres from arrays already checked (decoded shared predictions), without checking them
        again (the control cycle builds them every cycle)."""
        spheres = object.__new__(cls)
        fields = {"radius_m": radius_m, "times_s": times_s, "center_m": center_m, "cov_m2": cov_m2}
        for name, value in fields.items():
            object.__setattr__(spheres, name, value)
        return spheres

    @property
    def dim(self) -> int:
        return self.center_m.shape[-1]

    def __len__(self) -> int:
        return len(self.radius_m)

    def at(self, times_s: ArrayLike) -> tuple[Array, Array]:
        """The mean centres (n, T, c) and their covariances (n, T, c, c) at ``times_s`` (T,)."""
        return interpolated(self.times_s, self.center_m, self.cov_m2, times_s)
