"""The boxes' narrow phase in numpy: :func:`companion.lqg.boxes_compiled.box_intervals`'s formulas in
the same order of operations, as array operations over every (triple, chunk time, face) at once
instead of loops, so both give the same intervals bit for bit. For where numba cannot run
(:mod:`companion.lqg.boxes`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def slab(q: Array, p: Array) -> tuple[Array, Array]:
    """The open interval of s where p_i s < q_i for every face i (the last axis): inside a box
    whose faces are n_i . mean(s) < margin_i, with q = margin - n . alpha and p = n . beta."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = q / p
    lo = np.max(np.where(p < 0, ratio, -np.inf), axis=-1)
    hi = np.min(np.where(p > 0, ratio, np.inf), axis=-1)
    never = np.any((p == 0) & (q <= 0), axis=-1)
    return np.where(never, np.inf, lo), np.where(never, -np.inf, hi)


def overlaps(
    center: Array, ext: Array, tube_lo: Array, tube_hi: Array, prune: bool
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(obstacle, chunk, segment) triples whose bounds center +- ext (n, K, c) meet the tube boxes
    (K, m, c), in that order; without ``prune``, all of them."""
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


def box_intervals(
    start: Array,
    step: Array,
    tube_lo: Array,
    tube_hi: Array,
    center: Array,
    ext: Array,
    normals: Array,
    offsets: Array,
    S: Array,
    kappa: float,
    prune: bool,
) -> tuple[Array, Array, NDArray[np.int64]]:
    """The boxes' non-empty intervals (lo, hi, segment), flattened; see the compiled kernel."""
    b, k, j = overlaps(center, ext, tube_lo, tube_hi, prune)
    K, Tc, _, c = start.shape
    times = np.minimum(k[:, None] * Tc + np.arange(Tc), len(S) - 1)  # (P, Tc): grid times
    St = S[times]  # (P, Tc, c, c)
    n = normals[b][:, None]  # (P, 1, f, c)
    alpha, beta = start[k, :, j][:, :, None], step[k, :, j][:, :, None]  # (P, Tc, 1, c)
    shape = (len(b), Tc, normals.shape[1])
    var = np.zeros(shape)
    for r in range(c):  # n^T S n, the compiled kernel's order of sums
        acc = np.zeros(shape)
        for q in range(c):
            acc += n[..., q] * St[:, :, None, q, r]
        var += acc * n[..., r]
    n_alpha, n_beta = np.zeros(shape), np.zeros(shape)
    for q in range(c):
        n_alpha += alpha[..., q] * n[..., q]
        n_beta += beta[..., q] * n[..., q]
    margin = offsets[b][:, None, :] + kappa * np.sqrt(np.maximum(var, 0.0))
    lo, hi = (v.reshape(-1) for v in slab(margin - n_alpha, n_beta))
    keep = lo < hi
    return lo[keep], hi[keep], np.repeat(j, Tc)[keep]
