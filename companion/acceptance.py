"""The work a mission's acceptance may cost, bounded before any of it is done.

Accepting a valid mission builds its guiding path's keep-right lane (``keep_right_path``: every
segment sampled every 5 cm against every obstacle) and its camera-loss descent columns
(``failsafe.clear_columns``: every ``search_step_m`` along the path, every ``search_step_m`` down
to the floor, against every obstacle, in one vectorized query whose arrays grow with that
product). Both scale as path length x obstacles (the columns also with the path's height): a
valid 10 km zig-zag among 256 obstacles would take minutes and gigabytes. The companion counts
the point-to-obstacle distances first (:func:`acceptance_evaluations`) and rejects a mission over
``ACCEPT_BUDGET`` with the count and the budget (:func:`check_acceptance_budget`), before it builds
anything.

The budget: 5 million distances. Measured (the zig-zags of tests/test_mission_acceptance.py, the
controller and the columns built as the daemon builds them, on the 2-core development machine at
a load average of 12): an 18.5 m zig-zag 2 m up among 256 boxes counts 4.7 million and took
0.87 s; 3-Window, the costliest example, counts 0.15 million and took 0.16 s. That leaves a lab's
missions a wide margin and the upload's answer well inside the tools' 5 s query timeout.
"""

from __future__ import annotations

import math

from companion.control.neighbours import keep_right_evaluations
from mission.schema import Mission, MissionError

ACCEPT_BUDGET = 5_000_000  # point-to-obstacle distances a mission's acceptance may compute


def column_evaluations(mission: Mission, step_m: float) -> int:
    """An upper bound on ``failsafe.clear_columns``'s distances: a column every ``step_m`` of the
    path, each ``step_m`` from the path's highest point down to the floor, against every obstacle."""
    if mission.dim != 3 or not mission.world.obstacles:
        return 0
    columns = mission.path_length_m / step_m + 1
    heights = max(float(mission.path[:, 2].max()), 0.0) / step_m + 1
    return int(math.ceil(columns * heights * len(mission.world.obstacles)))


def acceptance_evaluations(mission: Mission, step_m: float) -> int:
    """Point-to-obstacle distances accepting ``mission`` computes, at most: the descent columns
    (every ``step_m``) and the keep-right lane."""
    lane = keep_right_evaluations(mission.path_length_m, len(mission.path) - 1, len(mission.world.obstacles))
    return column_evaluations(mission, step_m) + lane


def check_acceptance_budget(mission: Mission, step_m: float, budget: int = ACCEPT_BUDGET) -> None:
    """Raise MissionError, with the count and the budget, for a mission too costly to accept."""
    cost = acceptance_evaluations(mission, step_m)
    if cost > budget:
        raise MissionError(
            [
                f"mission: too costly to accept: its {mission.path_length_m:.0f} m path among "
                f"{len(mission.world.obstacles)} obstacles needs {cost:,} point-to-obstacle distances "
                f"(descent columns and keep-right lane), over the companion's budget of {budget:,}; "
                "split it into shorter missions or drop obstacles far from the path"
            ]
        )
