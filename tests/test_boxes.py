"""The boxes' narrow phase in numpy (companion/lqg/boxes_numpy.py) is the compiled kernel's
arithmetic: the same intervals, bit for bit, with and without the broad phase; and the intervals
are where the mean is inside the inflated box."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from companion.geometry import Box, ObstacleUnion
from companion.lqg import boxes, boxes_numpy
from companion.lqg.selector import broad_phase

K, TC, SEGMENTS = 4, 10, 3  # chunks, times per chunk, path segments
KAPPA = 2.3


def _scene(seed: int) -> dict:
    """Rotated boxes near the origin and chunked means start + s step with a growing S(t)."""
    rng = np.random.default_rng(seed)
    centres, halves = rng.uniform(-2, 2, (6, 3)), rng.uniform(0.2, 1.0, (6, 3))
    turns = Rotation.from_rotvec(rng.uniform(-1.5, 1.5, (6, 3))).as_matrix()
    obstacles = ObstacleUnion.of([Box(c - h, c + h, R) for c, h, R in zip(centres, halves, turns)], dim=3)
    T = K * TC - 3  # the last chunk padded, as the selector's is
    L = rng.normal(0.0, 0.1, (T, 3, 3)) * np.linspace(0.2, 1.0, T)[:, None, None]
    S = L @ L.transpose(0, 2, 1)
    start = rng.uniform(-3, 3, (K, TC, SEGMENTS, 3))
    step = rng.normal(0.0, 1.0, (K, TC, SEGMENTS, 3))
    step[0, 0, 0] = 0.0  # a mean that does not move along its segment
    lengths = rng.uniform(0.5, 3.0, SEGMENTS)
    end = start + lengths[None, None, :, None] * step
    tube = np.minimum(start, end).min(axis=1), np.maximum(start, end).max(axis=1)
    trace = np.einsum("tii->t", S)[np.minimum(np.arange(K * TC), T - 1)].reshape(K, TC).max(axis=1)
    grow = KAPPA * np.sqrt(trace) + 1e-6
    bp = broad_phase(obstacles)
    ext = bp.box_extent[:, None] + grow[None, :, None] * bp.box_growth[:, None]
    args = (start, step, *tube, bp.box_center, ext, obstacles.box_normals, obstacles.box_offsets, S, KAPPA)
    return {"args": args, "obstacles": obstacles, "S": S, "start": start, "step": step}


@pytest.mark.skipif(not boxes.COMPILED, reason="numba does not import here (or LQGO_NUMBA=0)")
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("prune", [True, False])
def test_the_compiled_kernel_is_the_numpy_arithmetic_bit_for_bit(seed: int, prune: bool) -> None:
    args = _scene(seed)["args"]
    compiled, plain = boxes.box_intervals(*args, prune), boxes_numpy.box_intervals(*args, prune)
    assert len(plain[0]) > 0
    for a, b in zip(compiled, plain):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("seed", range(8))
def test_the_broad_phase_drops_no_interval(seed: int) -> None:
    args = _scene(seed)["args"]
    pruned, every = boxes.box_intervals(*args, True), boxes.box_intervals(*args, False)
    kept = set(zip(*(v.tolist() for v in pruned)))
    assert kept == set(zip(*(v.tolist() for v in every)))


def _inside(normals: np.ndarray, margin: np.ndarray, start: np.ndarray, step: np.ndarray, s: float) -> bool:
    return bool(np.all(normals @ (start + s * step) < margin))


@pytest.mark.parametrize("seed", range(4))
def test_inside_each_interval_the_mean_is_inside_its_inflated_box_and_outside_beyond(seed: int) -> None:
    """Every (chunk, time, segment, box) on its own: the interval's midpoint is inside the box grown
    by kappa sigma of each face, points just beyond its ends are outside; with no interval, no
    point along the segment's line is inside."""
    scene = _scene(seed)
    obstacles, S, start, step = scene["obstacles"], scene["S"], scene["start"], scene["step"]
    normals, offsets = obstacles.box_normals, obstacles.box_offsets
    everywhere = (np.full((1, 1, 3), -1e9), np.full((1, 1, 3), 1e9))
    samples = np.linspace(-20.0, 20.0, 401)
    found = 0
    for kk, t, j, n in np.ndindex(K, TC, SEGMENTS, len(normals)):
        g = min(kk * TC + t, len(S) - 1)
        margin = offsets[n] + KAPPA * np.sqrt(np.einsum("fc,cd,fd->f", normals[n], S[g], normals[n]))
        alpha, beta = start[kk, t, j], step[kk, t, j]
        one = (alpha[None, None, None], beta[None, None, None], *everywhere, np.zeros((1, 3)))
        args = (*one, np.zeros((1, 1, 3)), normals[n : n + 1], offsets[n : n + 1], S[g : g + 1], KAPPA, False)
        lo, hi, _ = boxes.box_intervals(*args)
        if len(lo) == 0:
            assert not any(_inside(normals[n], margin, alpha, beta, s) for s in samples)
            continue
        found += 1
        if np.isfinite(lo[0]) and np.isfinite(hi[0]):
            assert _inside(normals[n], margin, alpha, beta, 0.5 * (lo[0] + hi[0]))
            slack = 1e-6 * (1.0 + hi[0] - lo[0])
            assert not _inside(normals[n], margin, alpha, beta, lo[0] - slack)
            assert not _inside(normals[n], margin, alpha, beta, hi[0] + slack)
    assert found > 0
