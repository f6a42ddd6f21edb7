"""Selecting a target outside the LQG-Obstacle along a guiding path (Section V-A, Eq. 25).

For a target c the predicted configuration at time t is N(a(t) + CG(t) c, S(t)) (Eq. 22-24).
The robot is unsafe at t when that distribution overlaps an obstacle by more than the chance
constraint allows. Both constraints inflate each obstacle face by kappa times the standard
deviation of the prediction along the face normal, and each sphere by kappa times the largest
standard deviation:

* ``ellipsoid`` (the paper's Eq. 25): kappa = sqrt(chi2_c^-1(1 - p_bar)), the p_bar contour
  ellipsoid of S(t) swept over the obstacle (the per-face offsets bound that Minkowski sum
  from outside, so this is a conservative form of Eq. 25).
* ``halfspace``: kappa = Phi^-1(1 - p_bar): a box is safe when, for one of its faces, the
  probability of being on the face's inner side is at most p_bar (which bounds the probability
  of being inside the box). Tighter than the ellipsoid for the same p_bar.

kappa is never negative, so the mean trajectory always avoids the obstacles: p_bar = 1 gives
the LQR-Obstacle of Eq. 13.

Modes: ``continuous`` treats the path parameter exactly: along a path segment the predicted
mean is affine in the arc length, so every (time, obstacle, segment) blocks one open interval
of it, found in closed form (slab test for boxes, a quadratic for spheres). ``bruteforce`` is
the paper's reference: a discrete candidate list, tested time step by time step.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Iterable, Literal, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2, norm

from companion.geometry import MovingObstacle, MovingSpheres, Obstacle, ObstacleUnion, Sphere, interpolated
from companion.lqg.closed_loop import ClosedLoopPrediction, InputPrediction, LinearGaussianModel

Array = NDArray[np.float64]
Constraint = Literal["halfspace", "ellipsoid"]
Mode = Literal["continuous", "bruteforce"]
Moving = Union[MovingObstacle, MovingSpheres]  # obstacles on trajectories, one or stacked
CONSTRAINTS: tuple[str, ...] = ("halfspace", "ellipsoid")
MODES: tuple[str, ...] = ("continuous", "bruteforce")
# The end of a segment is extended by this much (m) so that clipped intervals of neighbouring
# segments overlap at the shared vertex instead of leaving a false gap.
_SEAM = 1e-9


@lru_cache(maxsize=64)
def kappa(p_bar: float, constraint: str, dim: int) -> float:
    """The number of standard deviations an obstacle is inflated by for ``p_bar``."""
    if constraint == "ellipsoid":
        return float(np.sqrt(chi2.ppf(1.0 - p_bar, df=dim)))
    if constraint == "halfspace":
        return float(max(0.0, norm.ppf(1.0 - p_bar)))
    raise ValueError(f"constraint must be one of {CONSTRAINTS}, got {constraint!r}")


@dataclass(frozen=True)
class GuidingPath:
    """A polyline pi in configuration space, parametrized by arc length s (m)."""

    vertices: Array  # (m + 1, c)
    starts: Array  # (m, c) segment start points
    directions: Array  # (m, c) unit directions
    lengths: Array  # (m,)
    offsets: Array  # (m,) arc length at each segment start

    @classmethod
    def of(cls, path: ArrayLike, dim: int) -> "GuidingPath":
        V = np.asarray(path, dtype=float)
        if V.ndim == 1 and V.size == dim:
            V = V[None, :]
        if V.ndim != 2 or V.shape[0] == 0 or V.shape[1] != dim:
            raise ValueError(f"path must be a non-empty list of {dim}-D points, got shape {V.shape}")
        if not np.all(np.isfinite(V)):
            raise ValueError("path must be finite (no NaN or inf)")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(V, axis=0), axis=1) > 1e-12])
        V = V[keep]
        if len(V) == 1:  # a single point: one zero-length segment
            V = np.vstack([V, V])
        delta = np.diff(V, axis=0)
        lengths = np.linalg.norm(delta, axis=1)
        directions = delta / np.where(lengths > 0, lengths, 1.0)[:, None]
        offsets = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        return cls(V, V[:-1], directions, lengths, offsets)

    @property
    def length(self) -> float:
        return float(self.offsets[-1] + self.lengths[-1])

    def point_at(self, s: float) -> Array:
        """pi(s): the point at arc length s (clamped to the path)."""
        s = min(max(float(s), 0.0), self.length)
        j = self.segment_at(s)
        return self.starts[j] + (s - float(self.offsets[j])) * self.directions[j]

    def direction_at(self, s: float) -> Array:
        """The unit direction of the segment holding arc length s."""
        return self.directions[self.segment_at(s)]

    def segment_at(self, s: float) -> int:
        """The index of the segment holding arc length s (the first for s <= 0, the last past the end)."""
        j = int(np.searchsorted(self.offsets, s, side="right")) - 1
        return min(max(j, 0), len(self.lengths) - 1)

    def until(self, end_m: float) -> "GuidingPath":
        """The path from its start to arc length ``end_m`` (clamped): its own segments up to there,
        the last one cut, with no geometry recomputed (the selector's window, every cycle)."""
        if end_m >= self.length:
            return self
        end_m = max(float(end_m), 0.0)
        j = max(int(np.searchsorted(self.offsets, end_m, side="left")) - 1, 0)  # at a vertex: the one before
        last = self.starts[j] + (end_m - float(self.offsets[j])) * self.directions[j]
        lengths = self.lengths[: j + 1].copy()
        lengths[j] = end_m - float(self.offsets[j])
        vertices = np.vstack([self.vertices[: j + 1], last[None]])
        keep = slice(0, j + 1)
        return GuidingPath(vertices, self.starts[keep], self.directions[keep], lengths, self.offsets[keep])

    def section(self, start_m: float, end_m: float) -> Array:
        """The polyline from arc length ``start_m`` to ``end_m`` (backwards when ``end_m <
        start_m``): both end points and the vertices strictly between them. From the start to (or
        past) the end it is the path's own vertices."""
        if start_m <= 0.0 and end_m >= self.length:
            return self.vertices
        ends = self.offsets + self.lengths  # arc length of each vertex after the first
        lo, hi = min(start_m, end_m), max(start_m, end_m)
        inner = self.vertices[1:][(lo < ends) & (ends < hi)]
        return np.vstack(
            [
                self.point_at(start_m)[None],
                inner if start_m <= end_m else inner[::-1],
                self.point_at(end_m)[None],
            ]
        )

    def sample(self, spacing: float) -> tuple[Array, Array]:
        """Arc lengths every ``spacing`` m (and the end point) and the points there."""
        s = np.append(np.arange(0.0, self.length, spacing), self.length)
        return s, np.array([self.point_at(v) for v in s])

    def project(self, point: ArrayLike) -> float:
        """Arc length of the path point nearest to ``point``."""
        p = np.asarray(point, dtype=float)
        along = np.clip(np.einsum("mc,mc->m", p - self.starts, self.directions), 0.0, self.lengths)
        dist = np.linalg.norm(self.starts + along[:, None] * self.directions - p, axis=1)
        j = int(np.argmin(dist))
        return float(self.offsets[j] + along[j])


@dataclass(frozen=True)
class Selection:
    """The outcome of :func:`select_target`.

    ``target`` (c,) is the chosen configuration, ``path_param`` its arc length along the path
    (m) and ``safe`` whether it lies outside the LQG-Obstacle. When no point of the path is
    safe, ``safe`` is False, ``target`` is the current estimated configuration C x_hat (the
    caller should hold) and ``path_param`` is NaN. ``blocked`` lists the open arc-length
    intervals (k, 2) found inside the LQG-Obstacle (continuous mode; empty for bruteforce).
    """

    target: Array
    path_param: float
    safe: bool
    constraint: str
    mode: str
    blocked: Array


@dataclass(frozen=True)
class BroadPhase:
    """Axis-aligned bounds of a union's obstacles, for skipping those far from the predicted means.

    A box of half-sizes h about its centre m, its faces pushed out by at most r, lies within
    m +- |R| (h + r) (R: its axes as columns); a sphere within centre +- (radius + r).
    """

    box_center: Array  # (nb, c)
    box_extent: Array  # (nb, c): |R| h
    box_growth: Array  # (nb, c): |R| 1, the extent added per metre of face offset
    sphere_center: Array  # (ns, c)
    sphere_extent: Array  # (ns,)

    @classmethod
    def of(cls, obstacles: ObstacleUnion) -> "BroadPhase":
        c = obstacles.dim
        axes = obstacles.box_normals[:, :c, :]  # (nb, c, c): rows are the box's axes
        b = obstacles.box_offsets
        half, along = 0.5 * (b[:, :c] + b[:, c:]), 0.5 * (b[:, :c] - b[:, c:])
        absR = np.abs(axes).transpose(0, 2, 1)
        return cls(
            np.einsum("bic,bi->bc", axes, along),
            np.einsum("bci,bi->bc", absR, half),
            absR.sum(axis=2),
            obstacles.sphere_centers,
            obstacles.sphere_radii,
        )


# One BroadPhase per ObstacleUnion (unions are immutable; a caller reuses its union every cycle).
_BROAD_PHASES: dict[int, tuple[weakref.ref, BroadPhase]] = {}


def broad_phase(obstacles: ObstacleUnion) -> BroadPhase:
    """The cached :class:`BroadPhase` of ``obstacles``."""
    entry = _BROAD_PHASES.get(id(obstacles))
    if entry is not None and entry[0]() is obstacles:
        return entry[1]
    bp = BroadPhase.of(obstacles)
    key = id(obstacles)
    _BROAD_PHASES[key] = (weakref.ref(obstacles, lambda _ref: _BROAD_PHASES.pop(key, None)), bp)
    return bp


# Grid times per broad-phase chunk: obstacles are pruned per (chunk of times, path segment).
_CHUNK = 10
# Slack (m) on the broad-phase overlap tests, so round-off never prunes a touching pair.
_BROAD_SLACK = 1e-6


@dataclass(frozen=True)
class InputLimits:
    """lo <= u <= hi: the limits of the model's input u, each to be kept with probability at least
    1 - p_bar at t = 0 (the input commanded now) and at every grid time of the prediction. For a
    model linearized about an input u-bar, the vehicle's limits less u-bar."""

    lo: Array  # (m,)
    hi: Array  # (m,)

    def __post_init__(self) -> None:
        lo, hi = (np.asarray(v, dtype=float).reshape(-1) for v in (self.lo, self.hi))
        if lo.shape != hi.shape or not np.all(lo < hi):
            raise ValueError(f"input limits need lo < hi, input by input; got {lo} and {hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)


@dataclass(frozen=True)
class InputBounds:
    """The input limits as the selector tests them: the mean input a_u(t) + UG(t) c must stay
    within [lo + kappa sigma_i(t), hi - kappa sigma_i(t)] (T + 1, m), a pair of half-spaces in c
    per input and time (the chance constraint of a scalar Gaussian, exact)."""

    a: Array  # (T + 1, m)
    UG: Array  # (T + 1, m, c)
    lo: Array  # (T + 1, m)
    hi: Array  # (T + 1, m)

    @classmethod
    def of(cls, prediction: InputPrediction, x_hat: Array, limits: InputLimits, k: float, P0: Array | None):
        if prediction.UG.shape[1] != limits.lo.size:
            raise ValueError(
                f"input limits for {limits.lo.size} inputs, the model has {prediction.UG.shape[1]}"
            )
        sigma = np.sqrt(np.maximum(np.diagonal(prediction.cov(P0), axis1=1, axis2=2), 0.0))
        return cls(prediction.mean_offset(x_hat), prediction.UG, limits.lo + k * sigma, limits.hi - k * sigma)

    def violated(self, points: Array) -> NDArray[np.bool_]:
        """Which target points (n, c) break a limit at some time."""
        mu = self.a[:, None, :] + np.einsum("tmc,nc->tnm", self.UG, points)  # (T + 1, n, m)
        return np.any((mu > self.hi[:, None]) | (mu < self.lo[:, None]), axis=(0, 2))

    def intervals(self, path: GuidingPath) -> tuple[Array, Array, NDArray[np.int_]]:
        """Per (time, input, bound, segment), the open interval of arc length s along the segment
        (from its start) where the mean input a + UG (start + s d) = alpha + beta s is out of its
        bound: (lo, hi, segment)."""
        alpha = self.a[:, :, None] + np.einsum("tmc,jc->tmj", self.UG, path.starts)  # (T + 1, m, J)
        beta = np.einsum("tmc,jc->tmj", self.UG, path.directions)
        los, his = [], []
        for sign, bound in ((1.0, self.hi), (-1.0, self.lo)):  # out: sign (alpha + beta s - bound) > 0
            A, B = sign * (alpha - bound[:, :, None]), sign * beta
            with np.errstate(divide="ignore", invalid="ignore"):
                root = -A / B
            always = np.where(A > 0, -np.inf, np.inf)  # B = 0: out everywhere, or nowhere
            los.append(np.where(B > 0, root, np.where(B < 0, -np.inf, always)))
            his.append(np.where(B > 0, np.inf, np.where(B < 0, root, -always)))
        segments = np.broadcast_to(np.arange(len(path.lengths)), alpha.shape)
        return (
            np.concatenate([x.reshape(-1) for x in los]),
            np.concatenate([x.reshape(-1) for x in his]),
            np.concatenate([segments.reshape(-1)] * 2),
        )


@dataclass(frozen=True)
class MovingSet:
    """Moving obstacles sampled at the prediction's T grid times: each sphere's mean centre
    m_j(t) (T, ns, c), each box's face offsets b_i + n_i . m_j(t) (T, nb, 2c) (its normals do not
    turn), and every obstacle's position covariance Sigma_j(t). The chance constraint tests the
    relative Gaussian of the robot and the obstacle, N(mean - m_j(t), S(t) + Sigma_j(t)), with the
    static obstacles' formulas: a sphere inflated by kappa sqrt(lambda_max(S + Sigma_j)), a face by
    kappa sqrt(n^T (S + Sigma_j) n)."""

    sphere_center: Array  # (T, ns, c)
    sphere_radius: Array  # (ns,)
    sphere_cov: Array  # (T, ns, c, c)
    box_normals: Array  # (nb, 2c, c)
    box_offsets: Array  # (T, nb, 2c)
    box_cov: Array  # (T, nb, c, c)

    @classmethod
    def of(cls, obs: tuple[Moving, ...], times_s: Array, dim: int) -> "MovingSet":
        """``obs`` at ``times_s`` (T,), on the clock of their knots (checked by ``select_target``:
        :func:`_validated_moving`)."""
        spheres = [o for o in obs if isinstance(o, MovingObstacle) and isinstance(o.shape, Sphere)]
        moving_boxes = [o for o in obs if isinstance(o, MovingObstacle) and not isinstance(o.shape, Sphere)]
        T = len(times_s)
        centers: list[Array] = []
        covs: list[Array] = []
        radii: list[Array] = []
        if spheres:
            m_s, S_s = _sampled(spheres, times_s, dim)
            centers.append(m_s + np.array([o.shape.center for o in spheres])[None])
            covs.append(S_s)
            radii.append(np.array([o.shape.radius for o in spheres]))
        for group in (o for o in obs if isinstance(o, MovingSpheres)):
            m, S = group.at(times_s)  # (n, T, ...)
            centers.append(m.transpose(1, 0, 2))
            covs.append(S.transpose(1, 0, 2, 3))
            radii.append(group.radius_m)
        if moving_boxes:  # (a fleet's neighbours are all spheres: no union to pack)
            m_b, S_b = _sampled(moving_boxes, times_s, dim)
            boxes = ObstacleUnion.of([o.shape for o in moving_boxes], dim)
            normals = boxes.box_normals
            offsets = boxes.box_offsets[None] + np.einsum("bfc,tbc->tbf", normals, m_b)
        else:
            normals, offsets = np.zeros((0, 2 * dim, dim)), np.zeros((T, 0, 2 * dim))
            S_b = np.zeros((T, 0, dim, dim))
        return cls(
            sphere_center=_joined(centers, 1, (T, 0, dim)),
            sphere_radius=_joined(radii, 0, (0,)),
            sphere_cov=_joined(covs, 1, (T, 0, dim, dim)),
            box_normals=normals,
            box_offsets=offsets,
            box_cov=S_b,
        )

    def chance(self, S: Array, k: float) -> tuple[Array, Array]:
        """The inflated sphere radii (T, ns) and box face offsets (T, nb, 2c) for the robot's S(t)."""
        radius = self.sphere_radius[None]
        if self.sphere_radius.size:
            from companion.lqg import spheres  # compiled: loaded at the first sphere

            radius = spheres.inflated_radii(self.sphere_radius, S, self.sphere_cov, k)  # (T, ns)
        return radius, self.box_margin(S, k)

    def box_margin(self, S: Array, k: float) -> Array:
        """The boxes' inflated face offsets (T, nb, 2c) for the robot's S(t):
        b_i + n_i . m_j(t) + kappa sqrt(n_i^T (S + Sigma_j) n_i)."""
        if not len(self.box_normals):
            return self.box_offsets
        Nrm = self.box_normals
        face_var = np.einsum("bfc,tbcd,bfd->tbf", Nrm, S[:, None] + self.box_cov, Nrm)
        return self.box_offsets + k * np.sqrt(np.maximum(face_var, 0.0))


def _validated_moving(moving: Iterable[Moving], dim: int) -> tuple[Moving, ...]:
    obs = tuple(moving)
    for i, o in enumerate(obs):
        if not isinstance(o, (MovingObstacle, MovingSpheres)) or o.dim != dim:
            kinds = "MovingObstacle or MovingSpheres"
            raise ValueError(f"moving[{i}] must be a {dim}-D {kinds}, got {o!r:.80}")
    return obs


def _joined(parts: list[Array], axis: int, empty: tuple[int, ...]) -> Array:
    """``parts`` concatenated along ``axis``, without a copy when there is one; zeros of shape
    ``empty`` when there are none."""
    if not parts:
        return np.zeros(empty)
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=axis)


def _sampled(moving: list[MovingObstacle], times_s: Array, dim: int) -> tuple[Array, Array]:
    """The mean translations (T, n, c) and covariances (T, n, c, c) of ``moving`` at ``times_s``,
    those with as many knots as each other interpolated together (a fleet's neighbours)."""
    T = len(times_s)
    means, covs = np.empty((T, len(moving), dim)), np.empty((T, len(moving), dim, dim))
    groups: dict[int, list[int]] = {}
    for i, o in enumerate(moving):
        groups.setdefault(len(o.times_s), []).append(i)
    for idx in groups.values():
        knots = np.stack([moving[i].times_s for i in idx])
        mean = np.stack([moving[i].translation_m for i in idx])
        cov = np.stack([moving[i].cov_m2 for i in idx])
        m, S = interpolated(knots, mean, cov, times_s)  # (g, T, ...)
        means[:, idx], covs[:, idx] = m.transpose(1, 0, 2), S.transpose(1, 0, 2, 3)
    return means, covs


@dataclass(frozen=True)
class ChanceInputs:
    """Everything the selection tests need, for one estimate: mean offset a(t), CG(t), the
    configuration covariance S(t), kappa and the packed obstacles. The per-face and per-sphere
    inflations kappa * sigma (``box_margin``, ``sphere_radius``) are computed when used, and in
    ``blocked_intervals`` only for obstacles the broad phase keeps."""

    a: Array  # (T, c)
    CG: Array  # (T, c, c)
    S: Array  # (T, c, c)
    k: float
    obstacles: ObstacleUnion
    inputs: InputBounds | None = None  # the input limits, if the selection keeps them
    # the moving obstacles (configuration space), and the grid's times on their clock, if any
    moving: tuple[Moving, ...] = ()
    moving_times_s: Array | None = None

    @classmethod
    def of(
        cls,
        prediction: ClosedLoopPrediction,
        x_hat: Array,
        obstacles: ObstacleUnion,
        k: float,
        P0: Array | None,
        inputs: InputBounds | None = None,
        moving: tuple[Moving, ...] = (),
        moving_times_s: Array | None = None,
    ) -> "ChanceInputs":
        return cls(
            a=prediction.mean_offset(x_hat),
            CG=prediction.CG,
            S=prediction.position_cov(P0),
            k=float(k),
            obstacles=obstacles,
            inputs=inputs,
            moving=moving,
            moving_times_s=moving_times_s,
        )

    def face_margin(self, boxes: NDArray[np.int_] | slice) -> Array:
        """b_i + kappa sqrt(n_i^T S(t) n_i) for the faces of ``boxes`` (T, len(boxes), 2c)."""
        Nrm = self.obstacles.box_normals[boxes]  # (nb, f, c)
        normals = Nrm.reshape(-1, Nrm.shape[-1])  # (nb f, c): one batched matmul, not a 4-D einsum
        face_var = np.einsum("tnc,nc->tn", normals[None] @ self.S, normals).reshape(
            len(self.S), *Nrm.shape[:2]
        )
        return self.obstacles.box_offsets[boxes][None] + self.k * np.sqrt(np.maximum(face_var, 0.0))

    @cached_property
    def box_margin(self) -> Array:
        """Inflated face offsets of every box (T, nb, 2c)."""
        return self.face_margin(slice(None))

    @cached_property
    def sphere_inflation(self) -> Array:
        """kappa sqrt(lambda_max(S(t))) (T,)."""
        return self.k * np.sqrt(np.maximum(np.linalg.eigvalsh(self.S)[:, -1], 0.0))

    @cached_property
    def sphere_radius(self) -> Array:
        """Inflated radius of every sphere (T, ns)."""
        return self.obstacles.sphere_radii[None] + self.sphere_inflation[:, None]

    @cached_property
    def trace_S(self) -> Array:
        """tr S(t) (T,), clipped at 0."""
        return np.maximum(np.einsum("tii->t", self.S), 0.0)

    @cached_property
    def moving_set(self) -> MovingSet:
        """Every moving obstacle sampled at the grid's times."""
        return MovingSet.of(self.moving, self.moving_times_s, self.a.shape[1])

    @cached_property
    def moving_chance(self) -> tuple[Array, Array]:
        """The moving obstacles' inflated radii (T, ns) and face offsets (T, nb, 2c) (MovingSet.chance)."""
        return self.moving_set.chance(self.S, self.k)

    def blocked_points(self, points: Array) -> NDArray[np.bool_]:
        """Which target points lie inside the LQG-Obstacle: the paper's loop over time steps,
        dropping candidates as soon as one time step puts them in collision."""
        alive = np.ones(len(points), dtype=bool)
        Nrm, centers = self.obstacles.box_normals, self.obstacles.sphere_centers
        box_margin = self.box_margin if len(Nrm) else None
        sphere_radius = self.sphere_radius if len(centers) else None
        for t in range(len(self.a)):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            mu = self.a[t] + points[idx] @ self.CG[t].T  # (n, c) predicted means
            hit = np.zeros(idx.size, dtype=bool)
            if len(Nrm):
                hit |= np.any(np.all(np.einsum("bfc,nc->nbf", Nrm, mu) < box_margin[t], axis=2), axis=1)
            if len(centers):
                d = np.linalg.norm(mu[:, None, :] - centers[None], axis=2)
                hit |= np.any(d < sphere_radius[t][None], axis=1)
            if self.moving:
                hit |= self._moving_hit(t, mu)
            alive[idx[hit]] = False
        if self.inputs is not None:
            alive &= ~self.inputs.violated(points)
        return ~alive

    def _moving_hit(self, t: int, mu: Array) -> NDArray[np.bool_]:
        """Which predicted means (n, c) at grid time t are inside an inflated moving obstacle."""
        radius, margin = self.moving_chance
        moving = self.moving_set
        d = np.linalg.norm(mu[:, None, :] - moving.sphere_center[t][None], axis=2)
        inside_box = np.all(np.einsum("bfc,nc->nbf", moving.box_normals, mu) < margin[t][None], axis=2)
        return np.any(d < radius[t][None], axis=1) | np.any(inside_box, axis=1)

    def moving_intervals(
        self, start: Array, step: Array, tube: tuple[Array, Array], prune: bool = True
    ) -> tuple[Array, Array, Array]:
        """Per (time, moving obstacle, segment), the open interval of arc length along the segment
        inside the inflated obstacle, with the mean along segment j at the chunk's time t
        start[k, t, j] + s step[k, t, j] (K, Tc, m, c; the grid's last time fills the last chunk): (lo, hi,
        segment), flattened. The spheres, with their broad phase against the segments' tube boxes
        (``tube``: lo and hi, K, m, c), unless not ``prune``, and their exact inflation for the
        (chunk, sphere) pairs left, are one compiled loop
        (:func:`companion.lqg.spheres.moving_sphere_intervals`); boxes (few) are all tested."""
        K, Tc, m, c = start.shape
        tube_lo, tube_hi = tube
        moving = self.moving_set
        parts = []
        if moving.sphere_radius.size:
            from companion.lqg import spheres  # compiled: loaded at the first sphere

            spheres_at = (moving.sphere_center, moving.sphere_cov, self.S, self.trace_S, moving.sphere_radius)
            args = (start, step, tube_lo, tube_hi, *spheres_at, self.k, _BROAD_SLACK, prune)
            parts.append(spheres.moving_sphere_intervals(*args))
        if len(moving.box_normals):
            margin = moving.box_margin(self.S, self.k)  # the spheres' radii: in the kernel, pairs only
            T = len(self.a)
            start_t, step_t = start.reshape(-1, m, c)[:T], step.reshape(-1, m, c)[:T]  # the grid's own times
            Nrm = moving.box_normals.transpose(0, 2, 1)  # (nb, c, f)
            n_alpha = np.einsum("tjc,bcf->tbjf", start_t, Nrm)  # (T, nb, m, f)
            p = np.einsum("tjc,bcf->tbjf", step_t, Nrm)
            b_lo, b_hi = _slab(margin[:, :, None] - n_alpha, p)
            parts.append(
                (b_lo.reshape(-1), b_hi.reshape(-1), np.broadcast_to(np.arange(m), b_lo.shape).reshape(-1))
            )
        if not parts:
            return np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)
        los, his, segs = zip(*parts)
        return np.concatenate(los), np.concatenate(his), np.concatenate(segs)

    def blocked_intervals(self, path: GuidingPath, prune: bool = True) -> Array:
        """Open arc-length intervals (k, 2) of the path inside the LQG-Obstacle, exactly per
        (time, obstacle, segment).

        Broad phase: along segment j at time t the mean runs between the means of its two
        ends, so it stays in their bounding box; over a chunk of ``_CHUNK`` grid times, in the
        union of those. An obstacle whose bounds, grown by the chunk's largest inflation
        kappa sqrt(trace S) (>= every face's and sphere's kappa sigma), miss that box blocks
        nothing on segment j in that chunk and is skipped. The narrow phase is exact; with
        ``prune=False`` it tests every (obstacle, chunk, segment), with the same result."""
        T, c = self.a.shape
        K = -(-T // _CHUNK)
        # the grid's times in chunks, the last time repeated to fill the last chunk (if need be)
        pad = slice(None) if T == K * _CHUNK else np.minimum(np.arange(K * _CHUNK), T - 1)
        CGt = self.CG.transpose(0, 2, 1)
        start_t = self.a[:, None, :] + path.starts @ CGt  # (T, m, c): the mean at each segment's start
        step_t = path.directions @ CGt  # (T, m, c): its change per metre along the segment
        start = start_t[pad].reshape(K, _CHUNK, -1, c)  # (K, Tc, m, c)
        step = step_t[pad].reshape(K, _CHUNK, -1, c)
        end = start + path.lengths[None, None, :, None] * step
        tube_lo = np.minimum(start, end).min(axis=1)  # (K, m, c)
        tube_hi = np.maximum(start, end).max(axis=1)
        grow = self.k * np.sqrt(self.trace_S[pad].reshape(K, _CHUNK).max(axis=1)) + _BROAD_SLACK  # (K,)
        bp = broad_phase(self.obstacles)
        parts = []
        if len(bp.box_center):
            ext = bp.box_extent[:, None] + grow[None, :, None] * bp.box_growth[:, None]  # (nb, K, c)
            b, k, j = self._overlaps(bp.box_center, ext, tube_lo, tube_hi, prune)
            if b.size:
                parts.append((self._box_intervals(b, k, j, start, step, pad), j))
        if len(bp.sphere_center):
            ext = (bp.sphere_extent[:, None] + grow[None, :])[:, :, None]  # (ns, K, 1)
            b, k, j = self._overlaps(bp.sphere_center, ext, tube_lo, tube_hi, prune)
            if b.size:
                parts.append((self._sphere_intervals(b, k, j, start, step, pad), j))
        lo = [p[0][0].reshape(-1) for p in parts]  # flattened (P Tc,), with each one's segment
        hi = [p[0][1].reshape(-1) for p in parts]
        seg = [np.repeat(p[1], p[0][0].shape[1]) for p in parts]
        extra = []
        if self.moving:
            extra.append(self.moving_intervals(start, step, (tube_lo, tube_hi), prune))
        if self.inputs is not None:
            extra.append(self.inputs.intervals(path))
        for x_lo, x_hi, x_seg in extra:
            lo, hi, seg = lo + [x_lo], hi + [x_hi], seg + [x_seg]
        if not lo:
            return np.zeros((0, 2))
        return _arc_intervals(path, np.concatenate(lo), np.concatenate(hi), np.concatenate(seg))

    @staticmethod
    def _overlaps(
        center: Array, ext: Array, tube_lo: Array, tube_hi: Array, prune: bool
    ) -> tuple[Array, Array, Array]:
        """(obstacle, chunk, segment) triples whose bounds center +- ext (n, K, c) meet the tube boxes
        (K, m, c); without ``prune``, all of them."""
        if not prune:
            return tuple(np.indices((len(center), *tube_lo.shape[:2]), dtype=np.int64).reshape(3, -1))
        lo, hi = center[:, None, :] - ext, center[:, None, :] + ext  # (n, K, c)
        # First against the box around the whole tube (O(n)), then per chunk and segment.
        near = np.flatnonzero(
            np.all(
                (lo.min(axis=1) < tube_hi.max(axis=(0, 1))) & (hi.max(axis=1) > tube_lo.min(axis=(0, 1))),
                axis=1,
            )
        )
        lo, hi = lo[near], hi[near]
        meet = np.all((lo[:, :, None] < tube_hi[None]) & (hi[:, :, None] > tube_lo[None]), axis=3)
        b, k, j = np.nonzero(meet)  # over (near, K, m)
        return near[b], k, j

    def _box_intervals(
        self, b: Array, k: Array, j: Array, start: Array, step: Array, pad: Array | slice
    ) -> tuple[Array, Array]:
        """Slab test: mean(s) = alpha + s beta is inside the inflated box iff n_i . mean < b_i
        for every face i; each face bounds s from one side. Per triple and time (P, Tc)."""
        used_mask = np.zeros(len(self.obstacles.box_offsets), dtype=bool)
        used_mask[b] = True
        used = np.flatnonzero(used_mask)  # the boxes met, and where each triple's is among them
        which = np.cumsum(used_mask)[b] - 1
        K = start.shape[0]
        margin = self.face_margin(used)[pad].reshape(K, _CHUNK, len(used), -1)  # (K, Tc, nu, f)
        margin = margin[k, :, which]  # (P, Tc, f)
        NrmT = self.obstacles.box_normals[b].transpose(0, 2, 1)  # (P, c, f)
        n_alpha = start[k, :, j] @ NrmT  # (P, Tc, f)
        return _slab(margin - n_alpha, step[k, :, j] @ NrmT)

    def _sphere_intervals(
        self, b: Array, k: Array, j: Array, start: Array, step: Array, pad: Array | slice
    ) -> tuple[Array, Array]:
        """|alpha + s beta - center| < radius: the open interval between the quadratic's roots
        (compiled: :func:`companion.lqg.spheres.sphere_intervals`)."""
        from companion.lqg import spheres  # compiled: loaded at the first sphere

        K = start.shape[0]
        radius = (
            self.obstacles.sphere_radii[b][:, None] + self.sphere_inflation[pad].reshape(K, _CHUNK)[k]
        )  # (P, Tc)
        return spheres.sphere_intervals(start, step, k, j, self.obstacles.sphere_centers[b], radius)


def _slab(q: Array, p: Array) -> tuple[Array, Array]:
    """The open interval of s where p_i s < q_i for every face i (the last axis): inside a box
    whose faces are n_i . mean(s) < margin_i, with q = margin - n . alpha and p = n . beta."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = q / p
    lo = np.max(np.where(p < 0, ratio, -np.inf), axis=-1)
    hi = np.min(np.where(p > 0, ratio, np.inf), axis=-1)
    never = np.any((p == 0) & (q <= 0), axis=-1)
    return np.where(never, np.inf, lo), np.where(never, -np.inf, hi)


def _arc_intervals(path: GuidingPath, lo: Array, hi: Array, seg: NDArray[np.int_]) -> Array:
    """The open intervals (lo, hi) of arc length along segments ``seg`` (from each one's start) as
    intervals of the path's arc length (k, 2), the empty ones and those off their segment dropped;
    one reaching a segment's end is carried a hair past it (``_SEAM``), so that two meeting at a
    vertex leave no free point between them."""
    ell = path.lengths[seg]
    hit = (lo < hi) & (lo < ell) & (hi > 0)
    lo = np.where(lo <= 0, -_SEAM, lo)
    hi = np.where(hi >= ell, ell + _SEAM, hi)
    off = path.offsets[seg]
    return np.stack([(off + lo)[hit], (off + hi)[hit]], axis=1)


def merged_intervals(intervals: Array) -> Array:
    """The union of open intervals (k, 2) as disjoint ones, in order (two that only touch stay
    apart: the point between them is free)."""
    if len(intervals) == 0:
        return np.zeros((0, 2))
    order = np.argsort(intervals[:, 0])
    lo, hi = intervals[order, 0], intervals[order, 1]
    reach = np.maximum.accumulate(hi)
    starts = np.flatnonzero(np.concatenate([[True], lo[1:] >= reach[:-1]]))
    ends = np.concatenate([starts[1:] - 1, [len(lo) - 1]])
    return np.stack([lo[starts], reach[ends]], axis=1)


def furthest_free(intervals: Array, length: float) -> float | None:
    """The largest s in [0, length] outside every open interval, or None when there is none."""
    if len(intervals) == 0:
        return length
    last_lo, last_hi = merged_intervals(intervals)[-1]
    if not (last_lo < length < last_hi):
        return length
    return float(last_lo) if last_lo >= 0 else None


def _validated_inputs(
    model: LinearGaussianModel,
    x_hat: ArrayLike,
    p_bar: float,
    horizon: float,
    dt: float,
    constraint: str,
    mode: str,
) -> Array:
    if not isinstance(model, LinearGaussianModel):
        raise ValueError(f"model must be a LinearGaussianModel, got {type(model).__name__}")
    x = np.asarray(x_hat, dtype=float).reshape(-1)
    if x.size != model.n:
        raise ValueError(f"x_hat must have {model.n} components, got {x.size}")
    if not math.isfinite(float(x.sum())):  # a NaN or inf anywhere makes the sum non-finite
        raise ValueError("x_hat must be finite (no NaN or inf)")
    if not (isinstance(p_bar, (int, float, np.floating)) and 0.0 < float(p_bar) <= 1.0):
        raise ValueError(f"p_bar must be in (0, 1], got {p_bar!r}")
    if not (np.isfinite(horizon) and horizon > 0):
        raise ValueError(f"horizon must be > 0 s, got {horizon!r}")
    if not (np.isfinite(dt) and 0 < dt <= horizon):
        raise ValueError(f"dt must be in (0, horizon], got {dt!r}")
    if constraint not in CONSTRAINTS:
        raise ValueError(f"constraint must be one of {CONSTRAINTS}, got {constraint!r}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    return x


def time_grid(horizon: float, dt: float) -> Array:
    """The prediction times dt, 2 dt, ..., horizon (0 < t <= T)."""
    return dt * np.arange(1, int(round(horizon / dt)) + 1)


def select_target(
    model: LinearGaussianModel,
    x_hat: ArrayLike,
    path: ArrayLike | GuidingPath,
    obstacles: Iterable[Obstacle] | ObstacleUnion,
    p_bar: float,
    horizon: float = 4.0,
    constraint: Constraint = "halfspace",
    *,
    mode: Mode = "continuous",
    dt: float = 0.05,
    P0: ArrayLike | None = None,
    spacing: float = 0.02,
    broad_phase: bool = True,
    input_limits: InputLimits | None = None,
    moving: Iterable[Moving] = (),
    time_s: float = 0.0,
) -> Selection:
    """The target c furthest along ``path`` outside the LQG-Obstacle LQG^p_bar(x_hat) (Eq. 25).

    ``path`` is the guiding polyline's vertices, or a :class:`GuidingPath` (as a controller keeps
    one, and its window :meth:`GuidingPath.until`, instead of rebuilding it every cycle).
    ``obstacles`` are configuration-space obstacles (robot radius added). The closed loop is
    predicted on 0 < t <= ``horizon`` every ``dt`` s; the prediction is cached per model and
    grid. ``P0`` replaces Eq. 18's steady-state P as the initial estimation covariance (e.g.
    the EKF's current one). ``spacing`` (m) is the candidate spacing of ``bruteforce``.
    ``broad_phase=False`` makes ``continuous`` test every obstacle against every path segment
    (the narrow phase alone: the same target, slower; for measuring what the broad phase saves);
    ``bruteforce`` has no broad phase and ignores it. ``input_limits`` adds the paper's other
    future work: the predicted input u(t) = -L x_hat(t) + E c is affine in c, so keeping each input
    within its limits with probability at least 1 - ``p_bar`` (at t = 0 and every grid time) blocks
    the targets beyond a pair of half-spaces per input and time, as an obstacle's faces do
    (:class:`InputBounds`). ``moving`` are obstacles on known trajectories with uncertain
    positions (:class:`~companion.geometry.MovingObstacle`, or many spheres stacked in one
    :class:`~companion.geometry.MovingSpheres`; configuration space, like
    ``obstacles``), ``time_s`` the time of x_hat on their clock: at grid time t each is tested
    where it is at ``time_s`` + t, with its covariance added to the robot's (:class:`MovingSet`).
    """
    x = _validated_inputs(model, x_hat, p_bar, horizon, dt, constraint, mode)
    guide = path if isinstance(path, GuidingPath) else GuidingPath.of(path, model.c)
    if guide.vertices.shape[1] != model.c:
        raise ValueError(f"path must be {model.c}-D, got {guide.vertices.shape[1]}-D")
    union = ObstacleUnion.of(obstacles, dim=model.c)
    P = None if P0 is None else np.asarray(P0, dtype=float)
    times = time_grid(horizon, dt)
    bounds = None
    if input_limits is not None:
        k_u = kappa(float(p_bar), "halfspace", 1)  # one scalar Gaussian per limit: exact
        bounds = InputBounds.of(model.input_prediction(times), x, input_limits, k_u, P)
    moving = _validated_moving(moving, model.c)
    if moving and not math.isfinite(time_s):
        raise ValueError(f"time_s must be finite, got {time_s!r}")
    inputs = ChanceInputs.of(
        model.prediction(times),
        x,
        union,
        kappa(float(p_bar), constraint, model.c),
        P,
        inputs=bounds,
        moving=moving,
        moving_times_s=float(time_s) + times if moving else None,
    )
    if mode == "continuous":
        blocked = inputs.blocked_intervals(guide, broad_phase)
        s = furthest_free(blocked, guide.length)
    else:
        if not (np.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be > 0 m, got {spacing!r}")
        blocked = np.zeros((0, 2))
        s_cand, points = guide.sample(spacing)
        free = ~inputs.blocked_points(points)
        s = float(s_cand[free][-1]) if np.any(free) else None
    if s is None:
        return Selection(model.C @ x, float("nan"), False, constraint, mode, blocked)
    return Selection(guide.point_at(s), float(s), True, constraint, mode, blocked)
