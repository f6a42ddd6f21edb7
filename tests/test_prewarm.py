"""No cache miss in flight (docs/benchmarks.md): the models along a mission's guiding path are
built ahead of need, and a cell's model is the same whoever builds it, in whatever order."""

from __future__ import annotations

import threading

import numpy as np

from companion.control.controller import LqgObstacleController
from companion.models import wind as air
from companion.tools.inprocess import fly_in_process, params_for
from mission.examples import load_example

MISSION = load_example("3-window")
PARAMS = params_for(MISSION)


def test_a_prewarmed_flight_meets_no_cache_miss():
    controller = LqgObstacleController(MISSION, PARAMS)
    built = controller.prewarm()
    assert built == len(controller.cells_along_path(0.0)) - 1  # all but the start's, built at once
    visited = []
    fly_in_process(MISSION, seed=0, observer=lambda c: visited.append(c.x_hat))
    misses = controller.lqg.misses
    for x_hat in visited:
        controller.lqg.model_for(x_hat)
    assert controller.lqg.misses == misses and len(visited) > 100


def test_a_cell_is_the_same_model_whoever_builds_it():
    warm, cold = LqgObstacleController(MISSION, PARAMS), LqgObstacleController(MISSION, PARAMS)
    warm.prewarm()
    point = warm.path_point(0.6 * warm.path_length_m)
    x = air.hover_state(point, 0.0, PARAMS, warm.lqg.config.wind)
    (K_warm, P_warm), (K_cold, P_cold) = (c.lqg.model_for(x)[0].kalman for c in (warm, cold))
    np.testing.assert_array_equal(K_warm, K_cold)  # built in another order: bit for bit the same
    np.testing.assert_array_equal(P_warm, P_cold)


def test_a_prewarm_stops_when_told():
    controller = LqgObstacleController(MISSION, PARAMS)
    stop = threading.Event()
    stop.set()
    assert controller.prewarm(stop=stop) == 0 and controller.lqg.prewarmed == 0
