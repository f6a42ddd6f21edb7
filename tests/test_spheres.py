"""The spheres' narrow phase in numpy (companion/lqg/spheres_numpy.py) is the compiled kernels'
arithmetic: the same selections, bit for bit, on moving and still spheres, and the numpy kernels
are what a process gets with LQGO_NUMBA=0 (a board without numba) without importing numba."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import test_moving_obstacles as moving_tests

from companion.geometry import MovingObstacle, MovingSpheres, Sphere
from companion.lqg import select_target, spheres, spheres_compiled, spheres_numpy

# the paper quadrotor's model at a hover, on the moving obstacles' tests' path: their fixture
cell, START, PATH = moving_tests.cell, moving_tests.START, moving_tests.PATH
KERNELS = ("inflated_radii", "moving_sphere_intervals", "sphere_intervals")


def _scene(seed: int) -> tuple[list[Sphere], list]:
    """Still spheres near the path and moving ones (one by one and stacked, as a fleet's are)."""
    rng = np.random.default_rng(seed)
    still = [
        Sphere(START + rng.uniform([0.5, -1.0, -0.5], [6.0, 1.0, 0.5]), rng.uniform(0.2, 0.6))
        for _ in range(4)
    ]
    n = 12
    knots = START + rng.uniform([-1, -3, -1], [7, 3, 1], (n, 2, 3))
    std = rng.uniform(0.0, 0.3, n)
    one_by_one = [
        MovingObstacle.isotropic(Sphere([0, 0, 0], 0.4), [[0.0, *a], [4.0, *b]], s)
        for (a, b), s in zip(knots, std)
    ]
    cov = (std**2)[:, None, None, None] * np.eye(3) * np.ones((n, 2, 1, 1))
    stacked = MovingSpheres(np.full(n, 0.4), np.tile([0.0, 4.0], (n, 1)), knots, cov)
    return still, [one_by_one, [stacked]]


def _select(model, dx, still, moving, kernels) -> list:
    """The selection with the given kernel module standing in for the spheres' (the selector calls
    them through companion.lqg.spheres at each use)."""
    saved = {name: getattr(spheres, name) for name in KERNELS}
    try:
        for name in KERNELS:
            setattr(spheres, name, getattr(kernels, name))
        return [
            select_target(model, dx, PATH, still, 0.01, moving=m, time_s=0.0, broad_phase=prune)
            for m in moving
            for prune in (True, False)
        ]
    finally:
        for name, kernel in saved.items():
            setattr(spheres, name, kernel)


@pytest.mark.parametrize("seed", range(12))
def test_numpy_kernels_select_as_the_compiled_ones(cell, seed):
    model, dx = cell
    still, moving = _scene(seed)
    compiled = _select(model, dx, still, moving, spheres_compiled)
    in_numpy = _select(model, dx, still, moving, spheres_numpy)
    for a, b in zip(compiled, in_numpy):
        assert a.safe == b.safe
        assert np.array_equal(a.path_param, b.path_param, equal_nan=True)
        assert np.array_equal(a.blocked, b.blocked, equal_nan=True)
        assert np.array_equal(a.target, b.target, equal_nan=True)


def test_the_kernels_agree_on_degenerate_covariances():
    """The eigenvalue's corners: a zero matrix, a multiple of I, a rank-one one, 2-D and 3-D."""
    rng = np.random.default_rng(7)
    T, ns = 5, 4
    for c in (2, 3):
        S = np.zeros((T, c, c))
        cov = np.zeros((T, ns, c, c))
        cov[:, 1] = 0.04 * np.eye(c)
        v = rng.normal(size=c)
        cov[:, 2] = np.outer(v, v)
        a = rng.normal(size=(T, c, c))
        cov[:, 3] = a @ np.swapaxes(a, -1, -2)
        radius = rng.uniform(0.2, 0.6, ns)
        np.testing.assert_array_equal(
            spheres_numpy.inflated_radii(radius, S, cov, 2.0),
            spheres_compiled.inflated_radii(radius, S, cov, 2.0),
        )


@pytest.mark.slow
def test_lqgo_numba_0_flies_numpy_without_importing_numba():
    """The selection's spheres and boxes, the EKF's Kalman steps and model terms alike
    (companion/estimation/kalman.py, model_terms.py)."""
    code = (
        "import sys, json; import companion.lqg.spheres as s, companion.lqg.boxes as b, "
        "companion.estimation.ekf, companion.estimation.kalman as k, companion.estimation.model_terms as m; "
        "compiled = [s.COMPILED, b.COMPILED, k.COMPILED, m.COMPILED]; "
        "print(json.dumps({'compiled': compiled, 'numba': 'numba' in sys.modules}))"
    )
    env = {**os.environ, spheres.NUMBA_ENV: "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == {"compiled": [False, False, False, False], "numba": False}
