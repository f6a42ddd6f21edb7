"""The EKF's compiled model terms (companion/models/model_compiled.py) are the numpy model
functions' numbers bit for bit, on every state layout, at any attitude (small, generic, near pi),
with the added states held (dead reckoning) too."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.estimation import model_terms
from companion.estimation.ekf_types import held_layout
from companion.models import quadrotor as quad
from companion.models import wind as air
from companion.models.airframe import load_airframe
from companion.models.disturbance import DisturbanceModel
from companion.models.wind import States, WindModel

LAYOUTS = [States(w, d) for w in (None, WindModel()) for d in (None, DisturbanceModel())]
pytestmark = pytest.mark.skipif(
    not model_terms.COMPILED, reason="numba does not import here (or LQGO_NUMBA=0)"
)


def _states(rng: np.random.Generator, layout: States) -> list[np.ndarray]:
    out = []
    for norm in (0.0, 1e-9, 1e-5, 0.3, 1.2, math.pi - 1e-6, math.pi):
        x = air.hover_state(
            rng.uniform(-3, 3, 3), rng.uniform(-math.pi, math.pi), quad.QuadrotorParams(), layout
        )
        x[3:6] = rng.normal(0, 1.5, 3)
        axis = rng.normal(size=3)
        x[6:9] = norm * axis / np.linalg.norm(axis)
        x[9:12] = rng.normal(0, 0.5, 3)
        x[12] = rng.uniform(3.0, 7.0)
        x[13:] = rng.normal(0, 0.5, layout.n - 13)
        if layout.scale is not None:
            x[layout.scale] = rng.choice([1.0, rng.uniform(0.7, 1.3)])
        out.append(x)
    return out


@pytest.mark.parametrize("airframe", ["paper", "hummingbird"])
@pytest.mark.parametrize("layout", LAYOUTS, ids=lambda s: f"n{s.n}")
def test_the_compiled_terms_are_the_numpy_models_bit_for_bit(airframe: str, layout: States) -> None:
    params = load_airframe(airframe).params
    terms = model_terms.ModelTerms(params)
    assert terms.compiled
    rng = np.random.default_rng(layout.n)
    for x in _states(rng, layout):
        u = np.array([*rng.normal(0, 1, 3), rng.uniform(2.0, 8.0)])
        for model in (layout, held_layout(layout)):
            f, A = terms.predict(x, u, model)
            np.testing.assert_array_equal(f, air.dynamics(x, u, params, model))
            np.testing.assert_array_equal(A, air.state_jacobian(x, u, params, model))
        h, H = terms.imu(x)
        h_np, H_np = air.imu_observation(x, params)
        np.testing.assert_array_equal(h, h_np)
        np.testing.assert_array_equal(H, H_np)


def test_a_file_without_drag_takes_the_numpy_functions() -> None:
    """a_ext is not folded into an effective wind there (its own terms): the kernels do not cover it."""
    assert not model_terms.ModelTerms(replace(quad.QuadrotorParams(), k_v=0.0)).compiled
