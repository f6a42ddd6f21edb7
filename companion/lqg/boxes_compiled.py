"""The boxes' part of the selection's narrow phase, compiled (numba, ahead of the first call).

Mean(s) = alpha + s beta along a path segment (Eq. 22) is inside a box inflated by the prediction's
uncertainty iff n_i . mean(s) < b_i + kappa sqrt(n_i^T S(t) n_i) for every face i; each face bounds
s from one side (a slab), and the box blocks the open interval between the tightest bounds.

Why compiled: one loop over (box, chunk, segment) does the broad phase and, per chunk time, the
faces' inflation, the slab and the bounds together; in numpy that was a chain of two dozen small
array calls (the overlap masks, gathers, einsums, the slab's masks) at microseconds each, more than
the arithmetic. :mod:`companion.lqg.boxes_numpy` is the same arithmetic in the same order as array
operations, for where numba cannot run (:mod:`companion.lqg.boxes` picks); both give the same
intervals bit for bit (tests/test_boxes.py). The signature is given, so importing this module
compiles the kernel (once per install) or loads it from numba's on-disk cache.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt

_f8, _i8 = nt.float64, nt.int64
_A4, _A3, _A2 = _f8[:, :, :, :], _f8[:, :, :], _f8[:, :]


@numba.njit
def _margins(margin, normals, offsets, box, S, kk, kappa):
    """Box ``box``'s faces inflated at chunk kk's times: margin[t, f] = b_f + kappa sqrt(n_f^T S n_f)
    at grid time min(kk Tc + t, T - 1)."""
    Tc, F, c, T = margin.shape[0], normals.shape[1], normals.shape[2], S.shape[0]
    for t in range(Tc):
        g = min(kk * Tc + t, T - 1)
        for f in range(F):
            var = 0.0
            for r in range(c):
                acc = 0.0
                for q in range(c):
                    acc += normals[box, f, q] * S[g, q, r]
                var += acc * normals[box, f, r]
            margin[t, f] = offsets[box, f] + kappa * math.sqrt(max(var, 0.0))


@numba.njit
def _interval(start, step, kk, t, jj, normals, box, margin):
    """The open interval of s where start[kk, t, jj] + s step[kk, t, jj] is inside box ``box``
    inflated to ``margin[t]``: the tightest of its faces' one-sided bounds, (inf, -inf) for none."""
    c = start.shape[3]
    s_lo, s_hi = -np.inf, np.inf
    for f in range(normals.shape[1]):
        n_alpha, n_beta = 0.0, 0.0
        for q in range(c):
            n_alpha += start[kk, t, jj, q] * normals[box, f, q]
            n_beta += step[kk, t, jj, q] * normals[box, f, q]
        bound = margin[t, f] - n_alpha
        if n_beta < 0.0:
            s_lo = max(s_lo, bound / n_beta)
        elif n_beta > 0.0:
            s_hi = min(s_hi, bound / n_beta)
        elif bound <= 0.0:
            return np.inf, -np.inf
    return s_lo, s_hi


@numba.njit((_A4, _A4, _A3, _A3, _A2, _A3, _A3, _A2, _A3, _f8, nt.boolean), cache=True, nogil=True)
def box_intervals(start, step, tube_lo, tube_hi, center, ext, normals, offsets, S, kappa, prune):
    """The boxes' non-empty intervals (lo, hi, segment), flattened, for the chunked means
    start + s step (K, Tc, m, c) of ``ChanceInputs.blocked_intervals``: box n (faces with normals
    (nb, f, c) and offsets (nb, f)) against segment j over chunk k, at chunk time t (grid time
    min(k Tc + t, T - 1) of the configuration covariance S (T, c, c)).

    Broad phase (if ``prune``): a box whose bounds center +- ext[n, k] (grown by a bound on its
    faces' inflation over chunk k) miss segment j's tube box (tube_lo, tube_hi: K, m, c) blocks
    nothing there. In the order box, chunk, segment, time."""
    K, Tc, m, c = start.shape
    nb = center.shape[0]
    size = nb * K * m * Tc
    lo, hi, seg = np.empty(size), np.empty(size), np.empty(size, np.int64)
    margin = np.empty((Tc, normals.shape[1]))
    q = 0
    for n in range(nb):
        for kk in range(K):
            inflated = False  # the box's faces at this chunk's times, once for all its segments
            for jj in range(m):
                if prune:
                    meet = True
                    for i in range(c):
                        box_lo, box_hi = center[n, i] - ext[n, kk, i], center[n, i] + ext[n, kk, i]
                        meet &= box_lo < tube_hi[kk, jj, i] and box_hi > tube_lo[kk, jj, i]
                    if not meet:
                        continue
                if not inflated:
                    _margins(margin, normals, offsets, n, S, kk, kappa)
                    inflated = True
                for t in range(Tc):
                    lo[q], hi[q] = _interval(start, step, kk, t, jj, normals, n, margin)
                    if lo[q] < hi[q]:
                        seg[q] = jj
                        q += 1
    return lo[:q], hi[:q], seg[:q]
