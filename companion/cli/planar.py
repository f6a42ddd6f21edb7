"""`lqgo planar` and `lqgo montecarlo`: the paper's planar robot (Figs. 2-6), figures under runs/planar.

The experiments and figures are in :mod:`companion.tools.planar.demo`; this module reads the
flags, runs them and prints the results (a table, or one JSON line per run with --json).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.argtypes import positive_int, probability
from companion.jsonsafe import dumps
from companion.lqg import CONSTRAINTS
from companion.tools.planar.flight import PlanarFlightConfig
from companion.tools.planar.montecarlo import MonteCarloConfig

if TYPE_CHECKING:
    from companion.tools.planar.demo import PlanarScenario
    from companion.tools.planar.flight import FlightTrace

DEFAULT_OUT = Path("runs/planar")
NOISY_RUNS = 5  # the noisy executions of Fig. 5b
BOTH = "both"  # `lqgo montecarlo --constraint both`: every chance constraint, one figure


# ---------------------------------------------------------------------------------------------
# lqgo planar


def run_planar(args: argparse.Namespace) -> int:
    from companion.tools.planar.demo import (
        figure_corridor_lqg,
        figure_corridor_lqr,
        figure_lqg_obstacle,
        figure_lqr_obstacle,
        l_corridor,
    )

    out, scn = Path(args.out), l_corridor()
    ml, noisy = _fly_corridor(scn, args.constraint, args.max_duration, args.seed)
    written = [
        figure_lqr_obstacle(out),
        figure_lqg_obstacle(out),
        figure_corridor_lqr(scn, ml[1.0], out),
        figure_corridor_lqg(scn, ml, noisy, out),
    ]
    runs = [("ML", p, trace) for p, trace in ml.items()]
    runs += [(f"noisy seed {args.seed + k}", scn.p_bar, trace) for k, trace in enumerate(noisy)]
    rows = [_row(name, p, args.constraint, trace) for name, p, trace in runs]
    if args.json:
        for row in rows:
            print(dumps(row))
    else:
        _print_table(rows, args.constraint)
        print("figures: " + ", ".join(str(p) for p in written))
    return 0


def _fly_corridor(
    scn: PlanarScenario, constraint: str, max_duration_s: float, seed: int
) -> tuple[dict[float, FlightTrace], list[FlightTrace]]:
    """Maximum-likelihood flights for every p_bar of Fig. 5a, and the noisy ones of Fig. 5b."""
    from companion.models.planar import planar_model
    from companion.tools.planar.demo import P_BARS
    from companion.tools.planar.flight import fly_planar

    model = planar_model()
    base = PlanarFlightConfig(
        p_bar=scn.p_bar,
        constraint=constraint,
        max_duration_s=max_duration_s,
        goal_tolerance_m=scn.goal_tolerance_m,
    )

    def fly(config: PlanarFlightConfig) -> FlightTrace:
        return fly_planar(model, scn.x0, scn.path, scn.obstacles, config)

    ml = {p: fly(replace(base, p_bar=p, noisy=False)) for p in P_BARS}
    noisy = [fly(replace(base, noisy=True, seed=seed + k)) for k in range(NOISY_RUNS)]
    return ml, noisy


def _row(name: str, p_bar: float, constraint: str, trace: FlightTrace) -> dict[str, Any]:
    return dict(
        run=name,
        p_bar=p_bar,
        constraint=constraint,
        goal_reached=trace.goal_reached,
        time_to_goal_s=round(trace.time_to_goal_s, 2),
        min_clearance_m=round(trace.min_clearance_m, 3),
        select_ms_median=round(float(np.median(trace.select_ms)), 3),
        select_ms_p99=round(float(np.percentile(trace.select_ms, 99)), 3),
    )


def _print_table(rows: list[dict[str, Any]], constraint: str) -> None:
    print(f"L-Corridor, planar robot of Section V-B-1, {constraint} constraint")
    print(f"{'run':<16}{'p_bar':>7}{'goal':>6}{'t_goal s':>10}{'clear m':>9}{'select ms med/p99':>20}")
    for r in rows:
        goal = "yes" if r["goal_reached"] else "no"
        print(
            f"{r['run']:<16}{r['p_bar']:>7g}{goal:>6}{r['time_to_goal_s']:>10}"
            f"{r['min_clearance_m']:>9}{r['select_ms_median']:>11} / {r['select_ms_p99']}"
        )


# ---------------------------------------------------------------------------------------------
# lqgo montecarlo


def run_montecarlo(args: argparse.Namespace) -> int:
    from companion.models.planar import planar_model
    from companion.tools.planar.demo import FIG4_DISC, FIG4_STATE, fig6_target, figure_montecarlo
    from companion.tools.planar.montecarlo import run_trials

    constraints = CONSTRAINTS if args.constraint == BOTH else (args.constraint,)
    config = MonteCarloConfig(trials=args.trials, duration_s=args.duration, dt_s=args.dt, seed=args.seed)
    results = []
    for constraint in constraints:
        r = run_trials(
            planar_model(),
            FIG4_STATE,
            fig6_target(args.p_bar, constraint),
            [FIG4_DISC],
            args.p_bar,
            constraint,
            config,
        )
        results.append(r)
        if args.json:
            print(dumps(r.summary()), flush=True)
        else:
            print(
                f"{constraint}: {r.trials} trials in {r.seconds:.1f} s; max P(collision at t) = "
                f"{r.max_collision_prob_per_time:.2e} at t = {r.time_of_max_s:.2f} s "
                f"(p_bar = {r.p_bar:g}, {r.p_bar / max(r.max_collision_prob_per_time, 1e-12):.0f}x below); "
                f"cumulative = {r.cumulative_collision_prob:.2e}"
            )
    if not args.no_figure:
        path = figure_montecarlo(results, Path(args.out))
        if not args.json:
            print(f"figure: {path}")
    return 0


# ---------------------------------------------------------------------------------------------
# Flags


def register(subparsers: Any) -> None:
    """Add `lqgo planar` and `lqgo montecarlo` to the lqgo dispatcher."""
    flight, trials = PlanarFlightConfig(), MonteCarloConfig()
    p = subparsers.add_parser("planar", help="fly the planar robot through the L-Corridor and draw Figs. 2-5")
    _out_argument(p)
    p.add_argument(
        "--seed",
        type=int,
        default=flight.seed,
        help="first seed of the five noisy runs (default %(default)s)",
    )
    p.add_argument(
        "--constraint",
        choices=CONSTRAINTS,
        default=flight.constraint,
        help="chance constraint (default %(default)s)",
    )
    p.add_argument(
        "--max-duration",
        type=float,
        default=flight.max_duration_s,
        metavar="S",
        help="seconds per run before giving up (default %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="one JSON line per run")
    p.set_defaults(func=run_planar, extras=("sim",))

    m = subparsers.add_parser(
        "montecarlo", help="Fig. 6: collision probability of many noisy trials vs p_bar"
    )
    m.add_argument("--trials", type=positive_int, default=trials.trials, help="(default %(default)s)")
    m.add_argument(
        "--p-bar",
        type=probability,
        default=0.01,
        help="the bound on the probability of collision (default %(default)s)",
    )
    m.add_argument(
        "--constraint",
        choices=(*CONSTRAINTS, BOTH),
        default="ellipsoid",
        help="chance constraint, or both in one figure (default %(default)s)",
    )
    m.add_argument(
        "--duration",
        type=float,
        default=trials.duration_s,
        metavar="S",
        help="seconds simulated per trial (default %(default)s)",
    )
    m.add_argument(
        "--dt",
        type=float,
        default=trials.dt_s,
        metavar="S",
        help="collision sampling step (s); the dynamics are exact (default %(default)s)",
    )
    m.add_argument("--seed", type=int, default=trials.seed, help="(default %(default)s)")
    m.add_argument("--json", action="store_true", help="print one JSON object per constraint")
    _out_argument(m)
    m.add_argument("--no-figure", action="store_true")
    m.set_defaults(func=run_montecarlo, extras=("sim",))


def _out_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", metavar="DIR", default=str(DEFAULT_OUT), help="folder for the figures (default: %(default)s)"
    )
