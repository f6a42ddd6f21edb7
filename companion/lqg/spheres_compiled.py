"""The spheres' part of the selection's narrow phase, compiled (numba, ahead of the first call).

A sphere of radius r blocks the open interval of arc length s along a path segment where the
predicted mean alpha + s beta (Eq. 22) is closer to its centre than the inflated radius
r + kappa sqrt(lambda_max(S(t) + Sigma_j(t))): between the roots of
qa s^2 + 2 qb s + qc = 0 with qa = beta.beta, qb = rel.beta, qc = rel.rel - radius^2.

Why compiled: a fleet's neighbours are moving spheres. With 7 of them, every cycle tests each
against 80 grid times and 14 lane segments, and in numpy that is a fixed handful of array
calls at microseconds apiece (gathers, the closed-form eigenvalue, the roots), which cost more
than the arithmetic. One loop per kernel does the broad phase, the eigenvalue and the roots
together, on the grid's own arrays (no padded copies). The static spheres' roots use the same
scalar code, so each formula has one home here; :mod:`companion.lqg.spheres_numpy` is the same
arithmetic as array operations, for where numba cannot run (:mod:`companion.lqg.spheres` picks).

The signatures are given, so importing this module compiles the kernels (about 6 s, once per
install: ``python3 tasks.py`` does it at set-up), or loads them from numba's on-disk cache
(``__pycache__``; about 0.4 s with numba's own import).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt

_f8, _i8 = nt.float64, nt.int64
_jit = numba.njit(cache=True, nogil=True)


@_jit
def _largest_eigenvalue(S: np.ndarray, g: int, cov: np.ndarray, n: int) -> float:
    """lambda_max(S[g] + cov[g, n]) of a symmetric c x c sum: in closed form for c = 2 (the
    quadratic's larger root) and c = 3 (the trigonometric solution of the characteristic cubic:
    Smith, Comm. ACM 4(4), 1961: with q = tr(M) / 3, p^2 = tr((M - q I)^2) / 6 and
    r = det(M - q I) / (2 p^3), it is q + 2 p cos(arccos(r) / 3)), else by LAPACK."""
    c = S.shape[1]
    if c == 2:
        a, b, x = S[g, 0, 0] + cov[g, n, 0, 0], S[g, 1, 1] + cov[g, n, 1, 1], S[g, 0, 1] + cov[g, n, 0, 1]
        half = 0.5 * (a - b)
        return 0.5 * (a + b) + math.sqrt(half * half + x * x)
    if c != 3:
        return np.linalg.eigvalsh(S[g] + cov[g, n])[-1]
    a, b, d = S[g, 0, 0] + cov[g, n, 0, 0], S[g, 1, 1] + cov[g, n, 1, 1], S[g, 2, 2] + cov[g, n, 2, 2]
    x, y, z = S[g, 0, 1] + cov[g, n, 0, 1], S[g, 0, 2] + cov[g, n, 0, 2], S[g, 1, 2] + cov[g, n, 1, 2]
    q = (a + b + d) / 3.0
    a, b, d = a - q, b - q, d - q
    p = math.sqrt(max((a * a + b * b + d * d + 2.0 * (x * x + y * y + z * z)) / 6.0, 0.0))
    if p <= 0.0:  # M = q I
        return q
    if p**3 == 0.0:  # p of 1e-108 m^2 or less: q + 2 p bounds every eigenvalue
        return q + 2.0 * p
    det = a * b * d + 2.0 * x * y * z - a * z * z - b * y * y - d * x * x
    r = min(max(det / (2.0 * p**3), -1.0), 1.0)
    return q + 2.0 * p * math.cos(math.acos(r) / 3.0)


@_jit
def _inflated(radius: float, S: np.ndarray, g: int, cov: np.ndarray, n: int, kappa: float) -> float:
    """radius + kappa sqrt(lambda_max(S(t) + Sigma_n(t))) at grid time g."""
    return radius + kappa * math.sqrt(max(_largest_eigenvalue(S, g, cov, n), 0.0))


@_jit
def _interval(start: np.ndarray, step: np.ndarray, kk: int, t: int, j: int, centre: np.ndarray, r: float):
    """The open interval of s where |start[kk, t, j] + s step[kk, t, j] - centre| < r, as
    (lo, hi); (inf, -inf) when there is none. A mean that does not move with s is blocked
    everywhere or nowhere."""
    qa, qb, qc = 0.0, 0.0, 0.0
    for i in range(start.shape[3]):
        rel, beta = start[kk, t, j, i] - centre[i], step[kk, t, j, i]
        qa += beta * beta
        qb += rel * beta
        qc += rel * rel
    qc -= r * r
    if qa < 1e-18:
        return (-np.inf, np.inf) if qc < 0.0 else (np.inf, -np.inf)
    disc = qb * qb - qa * qc  # a quarter of the discriminant
    if disc <= 0.0:
        return np.inf, -np.inf
    root, inv = math.sqrt(disc), 1.0 / qa
    return (-qb - root) * inv, (-qb + root) * inv


_A4, _A3, _A2, _A1 = _f8[:, :, :, :], _f8[:, :, :], _f8[:, :], _f8[:]


@numba.njit((_A4, _A4, _i8[:], _i8[:], _A2, _A2), cache=True, nogil=True)
def sphere_intervals(start, step, k, j, centre, radius):
    """The still spheres' intervals per (triple, chunk time) (P, Tc): triple p is chunk k[p] of
    segment j[p] against the sphere of centre centre[p] (P, c) and inflated radius radius[p]
    (P, Tc); the mean along segment j at chunk time t is start[k, t, j] + s step[k, t, j]."""
    P, Tc = radius.shape
    lo, hi = np.empty((P, Tc)), np.empty((P, Tc))
    for p in range(P):
        for t in range(Tc):
            lo[p, t], hi[p, t] = _interval(start, step, k[p], t, j[p], centre[p], radius[p, t])
    return lo, hi


@numba.njit((_A4, _A4, _A3, _A3, _A3, _A4, _A3, _A1, _A1, _f8, _f8, nt.boolean), cache=True, nogil=True)
def moving_sphere_intervals(
    start, step, tube_lo, tube_hi, centre, cov, S, trace_S, radius, kappa, slack, prune
):
    """The moving spheres' non-empty intervals (lo, hi, segment), flattened, for the chunked
    means start + s step (K, Tc, m, c) of ``ChanceInputs.moving_intervals``; the sphere n at grid
    time g has mean centre[g, n] (T, ns, c) and covariance cov[g, n], the robot S[g] (its trace
    trace_S[g]); chunk k's time t is grid time min(k Tc + t, T - 1).

    Broad phase (if ``prune``): a sphere whose centres over chunk k, grown by a bound on its
    inflated radius there (radius + kappa sqrt(max tr(S + Sigma_n)) + ``slack``, which is at least
    radius + kappa sqrt(lambda_max(S + Sigma_n))), miss segment j's tube box (tube_lo, tube_hi:
    K, m, c) block nothing there. The exact inflation is worked out once per (chunk, sphere)
    pair left."""
    K, Tc, m, c = start.shape
    T, ns = centre.shape[0], radius.shape[0]
    size = K * ns * m * Tc
    lo, hi, seg = np.empty(size), np.empty(size), np.empty(size, np.int64)
    r, box_lo, box_hi = np.empty(Tc), np.empty(c), np.empty(c)
    q = 0
    for kk in range(K):
        for n in range(ns):
            if prune:
                box_lo[:], box_hi[:] = np.inf, -np.inf
                trace = 0.0
                for t in range(Tc):
                    g = min(kk * Tc + t, T - 1)
                    trace = max(trace, trace_S[g] + np.trace(cov[g, n]))
                    for i in range(c):
                        box_lo[i] = min(box_lo[i], centre[g, n, i])
                        box_hi[i] = max(box_hi[i], centre[g, n, i])
                grow = radius[n] + kappa * math.sqrt(trace) + slack
            inflated = False
            for j in range(m):
                if prune:
                    meet = True
                    for i in range(c):
                        meet &= box_lo[i] - grow < tube_hi[kk, j, i] and box_hi[i] + grow > tube_lo[kk, j, i]
                    if not meet:
                        continue
                if not inflated:
                    for t in range(Tc):
                        r[t] = _inflated(radius[n], S, min(kk * Tc + t, T - 1), cov, n, kappa)
                    inflated = True
                for t in range(Tc):
                    g = min(kk * Tc + t, T - 1)
                    lo[q], hi[q] = _interval(start, step, kk, t, j, centre[g, n], r[t])
                    if lo[q] < hi[q]:
                        seg[q] = j
                        q += 1
    return lo[:q], hi[:q], seg[:q]


@numba.njit((_A1, _A3, _A4, _f8), cache=True, nogil=True)
def inflated_radii(radius, S, cov, kappa):
    """Every moving sphere's inflated radius (T, ns) at every grid time:
    radius_n + kappa sqrt(lambda_max(S(t) + Sigma_n(t))), with cov (T, ns, c, c)."""
    T, ns = cov.shape[0], radius.shape[0]
    out = np.empty((T, ns))
    for g in range(T):
        for n in range(ns):
            out[g, n] = _inflated(radius[n], S, g, cov, n, kappa)
    return out
