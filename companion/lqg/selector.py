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
from typing import Iterable, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.geometry import Obstacle, ObstacleUnion
from companion.lqg.boxes_numpy import overlaps, slab
from companion.lqg.closed_loop import ClosedLoopPrediction, LinearGaussianModel
from companion.lqg.input_limits import InputBounds, InputLimits
from companion.lqg.moving import Moving, MovingSet, validated_moving
from companion.lqg.path import GuidingPath
from companion.lqg.quantiles import chi2_quantile, normal_quantile

Array = NDArray[np.float64]
Constraint = Literal["halfspace", "ellipsoid"]
Mode = Literal["continuous", "bruteforce"]
CONSTRAINTS: tuple[str, ...] = ("halfspace", "ellipsoid")
MODES: tuple[str, ...] = ("continuous", "bruteforce")
# The end of a segment is extended by this much (m) so that clipped intervals of neighbouring
# segments overlap at the shared vertex instead of leaving a false gap.
_SEAM = 1e-9


@lru_cache(maxsize=64)
def kappa(p_bar: float, constraint: str, dim: int) -> float:
    """The number of standard deviations an obstacle is inflated by for ``p_bar``."""
    if constraint == "ellipsoid":
        return float(np.sqrt(chi2_quantile(1.0 - p_bar, dim)))
    if constraint == "halfspace":
        return float(max(0.0, normal_quantile(1.0 - p_bar)))
    raise ValueError(f"constraint must be one of {CONSTRAINTS}, got {constraint!r}")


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
            b_lo, b_hi = slab(margin[:, :, None] - n_alpha, p)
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
            parts.append(self._box_intervals(start, step, (tube_lo, tube_hi), bp.box_center, ext, prune))
        if len(bp.sphere_center):
            ext = (bp.sphere_extent[:, None] + grow[None, :])[:, :, None]  # (ns, K, 1)
            b, k, j = overlaps(bp.sphere_center, ext, tube_lo, tube_hi, prune)
            if b.size:  # flattened (P Tc,), with each one's segment
                s_lo, s_hi = self._sphere_intervals(b, k, j, start, step, pad)
                parts.append((s_lo.reshape(-1), s_hi.reshape(-1), np.repeat(j, s_lo.shape[1])))
        lo, hi, seg = (list(column) for column in zip(*parts)) if parts else ([], [], [])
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

    def _box_intervals(
        self, start: Array, step: Array, tube: tuple[Array, Array], center: Array, ext: Array, prune: bool
    ) -> tuple[Array, Array, Array]:
        """Slab test: mean(s) = alpha + s beta is inside the inflated box iff n_i . mean < b_i
        for every face i; each face bounds s from one side. The non-empty intervals (lo, hi,
        segment) of the boxes whose bounds center +- ext meet the segments' ``tube`` boxes
        (compiled: :func:`companion.lqg.boxes.box_intervals`)."""
        from companion.lqg import boxes  # compiled: loaded when the controller is built

        faces = self.obstacles.box_normals, self.obstacles.box_offsets
        return boxes.box_intervals(start, step, *tube, center, ext, *faces, self.S, self.k, prune)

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
    moving = validated_moving(moving, model.c)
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
