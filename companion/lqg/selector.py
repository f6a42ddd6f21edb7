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

from dataclasses import dataclass
from typing import Iterable, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2, norm

from companion.geometry import Obstacle, ObstacleUnion
from companion.lqg.closed_loop import ClosedLoopPrediction, LinearGaussianModel

Array = NDArray[np.float64]
Constraint = Literal["halfspace", "ellipsoid"]
Mode = Literal["continuous", "bruteforce"]
CONSTRAINTS: tuple[str, ...] = ("halfspace", "ellipsoid")
MODES: tuple[str, ...] = ("continuous", "bruteforce")
# The end of a segment is extended by this much (m) so that clipped intervals of neighbouring
# segments overlap at the shared vertex instead of leaving a false gap.
_SEAM = 1e-9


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
        s = float(np.clip(s, 0.0, self.length))
        j = int(np.clip(np.searchsorted(self.offsets, s, side="right") - 1, 0, len(self.lengths) - 1))
        return self.starts[j] + (s - self.offsets[j]) * self.directions[j]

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
class ChanceInputs:
    """Everything the selection tests need, for one estimate: mean offset a(t), CG(t), the
    per-face and per-sphere inflation kappa * sigma, and the packed obstacles."""

    a: Array  # (T, c)
    CG: Array  # (T, c, c)
    box_margin: Array  # (T, nb, 2c)
    sphere_radius: Array  # (T, ns)
    obstacles: ObstacleUnion

    @classmethod
    def of(cls, prediction: ClosedLoopPrediction, x_hat: Array, obstacles: ObstacleUnion,
           k: float, P0: Array | None) -> "ChanceInputs":
        S = prediction.position_cov(P0)
        Nrm = obstacles.box_normals
        face_var = np.einsum("bfc,tcd,bfd->tbf", Nrm, S, Nrm)
        top_var = np.linalg.eigvalsh(S)[:, -1]
        return cls(
            a=prediction.mean_offset(x_hat),
            CG=prediction.CG,
            box_margin=obstacles.box_offsets[None] + k * np.sqrt(np.maximum(face_var, 0.0)),
            sphere_radius=obstacles.sphere_radii[None] + k * np.sqrt(np.maximum(top_var, 0.0))[:, None],
            obstacles=obstacles,
        )

    def blocked_points(self, points: Array) -> NDArray[np.bool_]:
        """Which target points lie inside the LQG-Obstacle: the paper's loop over time steps,
        dropping candidates as soon as one time step puts them in collision."""
        alive = np.ones(len(points), dtype=bool)
        Nrm, centers = self.obstacles.box_normals, self.obstacles.sphere_centers
        for t in range(len(self.a)):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            mu = self.a[t] + points[idx] @ self.CG[t].T  # (n, c) predicted means
            hit = np.zeros(idx.size, dtype=bool)
            if len(Nrm):
                hit |= np.any(np.all(np.einsum("bfc,nc->nbf", Nrm, mu) < self.box_margin[t], axis=2), axis=1)
            if len(centers):
                d = np.linalg.norm(mu[:, None, :] - centers[None], axis=2)
                hit |= np.any(d < self.sphere_radius[t][None], axis=1)
            alive[idx[hit]] = False
        return ~alive

    def blocked_intervals(self, path: GuidingPath) -> Array:
        """Open arc-length intervals (k, 2) of the path inside the LQG-Obstacle, exactly per
        (time, obstacle, segment)."""
        lo_parts, hi_parts = [], []
        if len(self.obstacles.box_normals):
            lo, hi = self._box_intervals(path)
            lo_parts.append(lo.reshape(-1, lo.shape[-1]))
            hi_parts.append(hi.reshape(-1, hi.shape[-1]))
        if len(self.obstacles.sphere_centers):
            lo, hi = self._sphere_intervals(path)
            lo_parts.append(lo.reshape(-1, lo.shape[-1]))
            hi_parts.append(hi.reshape(-1, hi.shape[-1]))
        if not lo_parts:
            return np.zeros((0, 2))
        lo, hi = np.concatenate(lo_parts), np.concatenate(hi_parts)  # (k, m) per segment
        ell = path.lengths[None]
        hit = (lo < hi) & (lo < ell) & (hi > 0)
        lo = np.where(lo <= 0, -_SEAM, lo)
        hi = np.where(hi >= ell, ell + _SEAM, hi)
        seg = np.broadcast_to(path.offsets[None], lo.shape)
        return np.stack([(seg + lo)[hit], (seg + hi)[hit]], axis=1)

    def _box_intervals(self, path: GuidingPath) -> tuple[Array, Array]:
        """Slab test: mean(s) = alpha + s beta is inside the inflated box iff n_i . mean < b_i
        for every face i; each face bounds s from one side."""
        Nrm = self.obstacles.box_normals  # (nb, f, c)
        nG = np.einsum("bfc,tcd->tbfd", Nrm, self.CG)  # (T, nb, f, c)
        n_alpha = np.einsum("bfc,tc->tbf", Nrm, self.a)[..., None] + nG @ path.starts.T  # (T, nb, f, m)
        p = nG @ path.directions.T
        q = self.box_margin[..., None] - n_alpha
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = q / p
        lo = np.max(np.where(p < 0, ratio, -np.inf), axis=2)
        hi = np.min(np.where(p > 0, ratio, np.inf), axis=2)
        never = np.any((p == 0) & (q <= 0), axis=2)
        return np.where(never, np.inf, lo), np.where(never, -np.inf, hi)  # (T, nb, m)

    def _sphere_intervals(self, path: GuidingPath) -> tuple[Array, Array]:
        """|alpha + s beta - center| < radius: the open interval between the quadratic's roots."""
        centers = self.obstacles.sphere_centers  # (ns, c)
        alpha = self.a[:, None, :] + path.starts @ self.CG.transpose(0, 2, 1)  # (T, m, c)
        beta = path.directions @ self.CG.transpose(0, 2, 1)  # (T, m, c)
        rel = alpha[:, None] - centers[None, :, None]  # (T, ns, m, c)
        qa = np.einsum("tmc,tmc->tm", beta, beta)[:, None]  # (T, 1, m)
        qb = 2.0 * np.einsum("tsmc,tmc->tsm", rel, beta)
        qc = np.einsum("tsmc,tsmc->tsm", rel, rel) - self.sphere_radius[..., None] ** 2
        disc = qb**2 - 4.0 * qa * qc
        root = np.sqrt(np.maximum(disc, 0.0))
        flat = qa < 1e-18  # the mean does not move with s: blocked everywhere or nowhere
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = np.where(flat, np.where(qc < 0, -np.inf, np.inf), (-qb - root) / (2.0 * qa))
            hi = np.where(flat, np.where(qc < 0, np.inf, -np.inf), (-qb + root) / (2.0 * qa))
        empty = ~flat & (disc <= 0)
        return np.where(empty, np.inf, lo), np.where(empty, -np.inf, hi)


def furthest_free(intervals: Array, length: float) -> float | None:
    """The largest s in [0, length] outside every open interval, or None when there is none."""
    if len(intervals) == 0:
        return length
    order = np.argsort(intervals[:, 0])
    lo, hi = intervals[order, 0], intervals[order, 1]
    reach = np.maximum.accumulate(hi)
    block_starts = np.flatnonzero(np.concatenate([[True], lo[1:] >= reach[:-1]]))
    last_lo, last_hi = lo[block_starts[-1]], reach[-1]
    if not (last_lo < length < last_hi):
        return length
    return float(last_lo) if last_lo >= 0 else None


def _validated_inputs(model: LinearGaussianModel, x_hat: ArrayLike, p_bar: float, horizon: float,
                      dt: float, constraint: str, mode: str) -> Array:
    if not isinstance(model, LinearGaussianModel):
        raise ValueError(f"model must be a LinearGaussianModel, got {type(model).__name__}")
    x = np.asarray(x_hat, dtype=float).reshape(-1)
    if x.size != model.n:
        raise ValueError(f"x_hat must have {model.n} components, got {x.size}")
    if not np.all(np.isfinite(x)):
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


def select_target(model: LinearGaussianModel, x_hat: ArrayLike, path: ArrayLike,
                  obstacles: Iterable[Obstacle] | ObstacleUnion, p_bar: float, horizon: float = 4.0,
                  constraint: Constraint = "halfspace", *, mode: Mode = "continuous", dt: float = 0.05,
                  P0: ArrayLike | None = None, spacing: float = 0.02) -> Selection:
    """The target c furthest along ``path`` outside the LQG-Obstacle LQG^p_bar(x_hat) (Eq. 25).

    ``obstacles`` are configuration-space obstacles (robot radius added). The closed loop is
    predicted on 0 < t <= ``horizon`` every ``dt`` s; the prediction is cached per model and
    grid. ``P0`` replaces Eq. 18's steady-state P as the initial estimation covariance (e.g.
    the EKF's current one). ``spacing`` (m) is the candidate spacing of ``bruteforce``.
    """
    x = _validated_inputs(model, x_hat, p_bar, horizon, dt, constraint, mode)
    guide = GuidingPath.of(path, model.c)
    union = ObstacleUnion.of(obstacles, dim=model.c)
    P = None if P0 is None else np.asarray(P0, dtype=float)
    inputs = ChanceInputs.of(model.prediction(time_grid(horizon, dt)), x, union,
                             kappa(float(p_bar), constraint, model.c), P)
    if mode == "continuous":
        blocked = inputs.blocked_intervals(guide)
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
