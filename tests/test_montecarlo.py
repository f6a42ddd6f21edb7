"""Statistical safety: the per-time collision frequency stays below p_bar (Fig. 6)."""

import json

import numpy as np
import pytest

from companion.cli import main
from companion.models.planar import planar_model
from companion.tools.planar.demo import FIG4_DISC, FIG4_STATE, fig6_target
from companion.tools.planar.montecarlo import MonteCarloConfig, run_trials

TRIALS = 40_000


@pytest.mark.slow
@pytest.mark.parametrize("constraint", ["ellipsoid", "halfspace"])
def test_collision_frequency_stays_below_p_bar(constraint):
    p_bar = 0.02
    result = run_trials(
        planar_model(),
        FIG4_STATE,
        fig6_target(p_bar, constraint),
        [FIG4_DISC],
        p_bar,
        constraint,
        MonteCarloConfig(trials=TRIALS, duration_s=6.0, seed=3),
    )
    # The target sits on the boundary, so collisions do happen ...
    assert result.cumulative_collision_prob > 0
    # ... but never more often than p_bar at any time: the observed maximum plus a 4-sigma
    # binomial margin (covering the ~300 time samples looked at) stays below the bound.
    margin = 4.0 * np.sqrt(p_bar * (1 - p_bar) / TRIALS)
    assert result.max_collision_prob_per_time + margin < p_bar, result.summary()


def test_seeded_runs_are_reproducible():
    args = (
        planar_model(),
        FIG4_STATE,
        fig6_target(0.05, "halfspace"),
        [FIG4_DISC],
        0.05,
        "halfspace",
        MonteCarloConfig(trials=2000, duration_s=2.0, seed=11),
    )
    assert run_trials(*args).collision_prob_per_time == run_trials(*args).collision_prob_per_time


@pytest.mark.slow
def test_cli_prints_one_json_object(capsys, tmp_path):
    assert main(["montecarlo", "--trials", "2000", "--duration", "2", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "trials",
        "p_bar",
        "constraint",
        "max_collision_prob_per_time",
        "cumulative_collision_prob",
        "seconds",
    ):
        assert key in out
    assert out["trials"] == 2000 and out["constraint"] == "ellipsoid"
    assert (tmp_path / "fig6_montecarlo_ellipsoid.png").exists()
