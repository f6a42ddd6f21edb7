"""The spheres' narrow phase in numpy: :mod:`companion.lqg.spheres_compiled`'s three kernels, the
same formulas in the same order of operations, as array operations over every (chunk, sphere,
segment, time) at once instead of loops. For where numba cannot run (:mod:`companion.lqg.spheres`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def largest_eigenvalue(M: Array) -> Array:
    """lambda_max of symmetric c x c matrices M (..., c, c): closed form for c = 2 and c = 3 (Smith,
    Comm. ACM 4(4), 1961), as the compiled kernel; else LAPACK."""
    c = M.shape[-1]
    if c == 2:
        a, b, x = M[..., 0, 0], M[..., 1, 1], M[..., 0, 1]
        half = 0.5 * (a - b)
        return 0.5 * (a + b) + np.sqrt(half * half + x * x)
    if c != 3:
        return np.linalg.eigvalsh(M)[..., -1]
    a, b, d = M[..., 0, 0], M[..., 1, 1], M[..., 2, 2]
    x, y, z = M[..., 0, 1], M[..., 0, 2], M[..., 1, 2]
    q = (a + b + d) / 3.0
    a, b, d = a - q, b - q, d - q
    p = np.sqrt(np.maximum((a * a + b * b + d * d + 2.0 * (x * x + y * y + z * z)) / 6.0, 0.0))
    p3 = p**3
    det = a * b * d + 2.0 * x * y * z - a * z * z - b * y * y - d * x * x
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.minimum(np.maximum(det / (2.0 * p3), -1.0), 1.0)
        lam = q + 2.0 * p * np.cos(np.arccos(r) / 3.0)
    lam = np.where(p3 == 0.0, q + 2.0 * p, lam)  # p of 1e-108 m^2 or less: q + 2 p bounds them all
    return np.where(p <= 0.0, q, lam)  # M = q I


def inflated_radii(radius: Array, S: Array, cov: Array, kappa: float) -> Array:
    """Every moving sphere's inflated radius (T, ns) at every grid time:
    radius_n + kappa sqrt(lambda_max(S(t) + Sigma_n(t))), with S (T, c, c) and cov (T, ns, c, c)."""
    lam = largest_eigenvalue(S[:, None] + cov)
    return radius[None, :] + kappa * np.sqrt(np.maximum(lam, 0.0))


def intervals(rel: Array, beta: Array, r: Array) -> tuple[Array, Array]:
    """The open intervals of s where |rel + s beta| < r (rel, beta: (..., c); r: (...)), as (lo, hi);
    (inf, -inf) where there is none. A mean that does not move with s is blocked everywhere or
    nowhere."""
    shape = np.broadcast_shapes(rel.shape[:-1], beta.shape[:-1], r.shape)
    qa, qb, qc = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    for i in range(rel.shape[-1]):  # the compiled kernel's order of sums
        qa += beta[..., i] * beta[..., i]
        qb += rel[..., i] * beta[..., i]
        qc += rel[..., i] * rel[..., i]
    qc -= r * r
    disc = qb * qb - qa * qc  # a quarter of the discriminant
    still = qa < 1e-18
    meets = ~still & (disc > 0.0)
    root = np.sqrt(np.where(meets, disc, 0.0))
    inv = 1.0 / np.where(meets, qa, 1.0)
    lo = np.where(meets, (-qb - root) * inv, np.inf)
    hi = np.where(meets, (-qb + root) * inv, -np.inf)
    inside = still & (qc < 0.0)
    return np.where(inside, -np.inf, lo), np.where(inside, np.inf, hi)


def sphere_intervals(
    start: Array, step: Array, k: NDArray[np.int64], j: NDArray[np.int64], centre: Array, radius: Array
) -> tuple[Array, Array]:
    """The still spheres' intervals per (triple, chunk time) (P, Tc): triple p is chunk k[p] of
    segment j[p] against the sphere of centre centre[p] (P, c) and inflated radius radius[p]
    (P, Tc); the mean along segment j at chunk time t is start[k, t, j] + s step[k, t, j]."""
    rel = start[k, :, j] - centre[:, None, :]  # (P, Tc, c)
    return intervals(rel, step[k, :, j], radius)


def moving_sphere_intervals(
    start: Array,
    step: Array,
    tube_lo: Array,
    tube_hi: Array,
    centre: Array,
    cov: Array,
    S: Array,
    trace_S: Array,
    radius: Array,
    kappa: float,
    slack: float,
    prune: bool,
) -> tuple[Array, Array, NDArray[np.int64]]:
    """The moving spheres' non-empty intervals (lo, hi, segment), flattened in the compiled
    kernel's order (chunk, sphere, segment, time), with its broad phase (``prune``): a sphere whose
    centres over chunk k, grown by a bound on its inflated radius there, miss segment j's tube box
    block nothing there."""
    K, Tc, m, c = start.shape
    T = centre.shape[0]
    g = np.minimum(np.arange(K)[:, None] * Tc + np.arange(Tc)[None, :], T - 1)  # (K, Tc) grid times
    centres = centre[g].transpose(0, 2, 1, 3)  # (K, ns, Tc, c)
    if prune:
        trace = np.maximum(0.0, (trace_S[g][:, :, None] + np.trace(cov[g], axis1=-2, axis2=-1)).max(axis=1))
        grow = (radius[None, :] + kappa * np.sqrt(trace) + slack)[:, :, None, None]  # (K, ns, 1, 1)
        box_lo, box_hi = centres.min(axis=2)[:, :, None, :], centres.max(axis=2)[:, :, None, :]
        meet = ((box_lo - grow < tube_hi[:, None]) & (box_hi + grow > tube_lo[:, None])).all(axis=-1)
    else:
        meet = np.ones((K, radius.shape[0], m), dtype=bool)
    r = inflated_radii(radius, S, cov, kappa)[g].transpose(0, 2, 1)[:, :, None, :]  # (K, ns, 1, Tc)
    rel = start.transpose(0, 2, 1, 3)[:, None] - centres[:, :, None]  # (K, ns, m, Tc, c)
    lo, hi = intervals(rel, step.transpose(0, 2, 1, 3)[:, None], r)
    keep = meet[..., None] & (lo < hi)
    seg = np.broadcast_to(np.arange(m, dtype=np.int64)[None, None, :, None], keep.shape)
    return lo[keep], hi[keep], seg[keep]
