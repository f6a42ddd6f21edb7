"""`lqgo bench` runs and prints well-formed results. No timing assertions: machines are noisy;
the benchmark prints, docs/benchmarks.md records."""

import math

import pytest
from strict_json import strict_loads

from companion.cli import main
from companion.tools.bench import PHASES, SCENARIOS

REQUIRED = (
    "scenario",
    "cycle_ms_median",
    "cycle_ms_p99",
    "select_ms_median",
    "bruteforce_select_ms_median",
    "speedup_vs_bruteforce",
)


@pytest.mark.slow
def test_bench_json_is_one_object_per_scenario(capsys):
    assert main(["bench", "--repeat", "3", "--json"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    results = [strict_loads(line) for line in lines]
    assert [r["scenario"] for r in results] == list(SCENARIOS)
    for r in results:
        for key in REQUIRED + tuple(f"{p}_ms_{s}" for p in PHASES for s in ("median", "p90", "p99", "max")):
            assert key in r, key
            assert key == "scenario" or (
                isinstance(r[key], (int, float)) and math.isfinite(r[key]) and r[key] >= 0
            ), key
        assert r["cycle_ms_median"] <= r["cycle_ms_p99"] <= r["cycle_ms_max"]
        # the same numbers in calibration units timed in the same run (docs/benchmarks.md)
        assert r["unit_ms"] > 0 and all(f"{p}_units_median" in r for p in PHASES)
        # each cycle in its own unit: the median of the ratios is near the ratio of the medians
        ratio_of_medians = r["cycle_ms_median"] / r["unit_ms"]
        assert ratio_of_medians / 2 < r["cycle_units_median"] < 2 * ratio_of_medians
        assert r["cycle_units_median"] <= r["cycle_units_p99"]
        assert r["frames"] > 0 and r["bruteforce_frames"] > 0
        assert r["flight_reached_goal"] and r["flight_collisions"] == 0
        # correctness, not speed: the continuous selector never stops short of bruteforce
        assert r["target_same_or_further"] == r["bruteforce_frames"]


def test_selection_without_the_broad_phase_picks_the_same_target():
    """``select_target(broad_phase=False)`` (bench --scaling's "every obstacle tested") is the
    narrow phase alone: the same blocked intervals, so the same target."""
    import numpy as np

    from companion.geometry import ObstacleUnion
    from companion.lqg import select_target
    from companion.tools.bench_scaling import _scaling_setup, random_boxes

    model, dx, P = _scaling_setup()
    path = np.array([[0.0, 0.0, 1.0], [6.0, 1.0, 1.2], [12.0, -1.0, 1.0]])
    union = ObstacleUnion.of(random_boxes(200, 20.0, np.random.default_rng(3), path), dim=3)
    with_bp, without = (
        select_target(model, dx, path, union, 0.03, 4.0, dt=0.05, P0=P, broad_phase=b) for b in (True, False)
    )
    assert with_bp.safe == without.safe and with_bp.path_param == without.path_param
    assert np.array_equal(np.sort(with_bp.blocked, axis=0), np.sort(without.blocked, axis=0))


@pytest.mark.slow
def test_scaling_plots_go_under_runs_unless_told(tmp_path):
    import argparse

    from companion.cli.bench import register
    from companion.tools.bench_scaling import plot_scaling

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    assert parser.parse_args(["bench"]).figures == "runs/bench"
    assert parser.parse_args(["bench", "--figures", "elsewhere"]).figures == "elsewhere"
    rows = [{"size": 10, "select_ms": 0.1, "no_broad_phase_ms": 0.2}, {"size": 100, "select_ms": 0.3}]
    paths = plot_scaling({"obstacles": rows, "segments": rows}, tmp_path / "figs")
    assert sorted(p.name for p in paths) == ["bench-scaling-obstacles.png", "bench-scaling-segments.png"]
    assert all(p.parent == tmp_path / "figs" and p.stat().st_size > 0 for p in paths)


@pytest.mark.slow
def test_bench_neighbours_json_rows_figure_and_the_slow_core(capsys, tmp_path):
    """`lqgo bench --neighbours`: a row for none and for each count, their ratios to the single
    vehicle's cycle, the figure, and the rehearsal it ran on (--slow-core is honoured, not ignored)."""
    argv = ["bench", "--neighbours", "1", "3", "--repeat", "1", "--slow-core", "2", "--json"]
    assert main([*argv, "--figures", str(tmp_path)]) == 0
    out = strict_loads(capsys.readouterr().out)
    assert (out["slow_core"], out["slow_core_by"]) == (2, "load")
    rows = out["neighbours"]
    assert [r["neighbours"] for r in rows] == [0, 1, 3]
    for r in rows:
        assert 0 < r["select_ms_median"] < r["cycle_ms_median"] <= r["cycle_ms_p99"], r
        assert r["median_vs_single"] == round(r["cycle_ms_median"] / rows[0]["cycle_ms_median"], 2)
        assert r["p99_vs_own_median"] >= 1.0
    assert (
        rows[0]["decode_core_fraction"]
        == 0
        < rows[1]["decode_core_fraction"]
        < rows[2]["decode_core_fraction"]
    )
    assert (
        out["figure"] == str(tmp_path / "bench-neighbours.png")
        and (tmp_path / "bench-neighbours.png").stat().st_size
    )
