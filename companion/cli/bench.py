"""`lqgo bench`: control-cycle speed against the paper's Table I, and how selection cost grows.

What is timed and how: :mod:`companion.tools.bench` (whose module level imports only numpy).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any, Callable

from companion.argtypes import positive_int
from companion.cli import add_estimate_wind_argument, add_slow_core_argument, controller_config_from
from companion.jsonsafe import dumps
from companion.tools.bench import FIGURES_DIR, REPEAT, SCENARIOS


def run_bench(args: argparse.Namespace) -> int:
    from companion.tools.bench import bench_scenario, machine
    from companion.tools.bench_neighbours import bench_neighbours
    from companion.tools.bench_scaling import plot_scaling, scaling
    from companion.tools.rehearsal import RehearsalError

    controller_config = controller_config_from(args)
    try:
        if args.neighbours:
            rows = _on_slow_core(
                args, lambda: bench_neighbours(args.neighbours, args.repeat, controller_config)
            )
            return _report_neighbours(args, rows)
        results = _on_slow_core(
            args, lambda: [bench_scenario(name, args.repeat, controller_config) for name in args.scenario]
        )
    except RehearsalError as exc:
        print(f"bench: {exc}", file=sys.stderr)
        return 2
    for r in results:
        r["slow_core"] = args.slow_core
        r["slow_core_by"] = args.slow_core_by
    if args.json:
        for r in results:
            print(dumps(r))
    else:
        m = machine()
        print(
            f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}, "
            f"BLAS threads {m['blas_threads']}"
        )
        print(_table(results))
    if args.scaling:
        res = scaling(repeat=args.scaling_repeat)
        paths = plot_scaling(res, Path(args.figures))
        if args.json:
            print(dumps({"scaling": res}))
        else:
            for key, rows in res.items():
                print(f"scaling with {key}: " + ", ".join(map(_scaling_point, rows)))
            print("figures: " + ", ".join(str(p) for p in paths))
    return 0


def _on_slow_core(args: argparse.Namespace, work: Callable[[], Any]) -> Any:
    """``work()``, pinned to the rehearsed slow core (``--slow-core N``: 1/N of one core) if asked,
    on every core again after."""
    from companion.tools.rehearsal import SlowCore

    allowed = os.sched_getaffinity(0)
    with SlowCore(args.slow_core, args.slow_core_by) as slow:
        if args.slow_core > 1:
            slow.pin()
        try:
            return work()
        finally:
            os.sched_setaffinity(0, allowed)


def _report_neighbours(args: argparse.Namespace, rows: list[dict[str, Any]]) -> int:
    """``--neighbours N ...``: the 3-Window cycle with 0 and N neighbours, one run, and the plot."""
    from companion.tools.bench import machine
    from companion.tools.bench_neighbours import plot_neighbours

    path = plot_neighbours(rows, Path(args.figures))
    rehearsal = {"slow_core": args.slow_core, "slow_core_by": args.slow_core_by}
    if args.json:
        print(dumps({"machine": machine(), **rehearsal, "neighbours": rows, "figure": str(path)}))
        return 0
    m = machine()
    slow = f", on 1/{args.slow_core} of a core ({args.slow_core_by})" if args.slow_core > 1 else ""
    print(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy {m['numpy']}{slow}")
    print(
        "neighbours  cycle median  cycle p99  select median  median/single  p99/own median  decoding (cores)"
    )
    for r in rows:
        print(
            f"{r['neighbours']:>10}  {r['cycle_ms_median']:>9.3f} ms  {r['cycle_ms_p99']:>6.3f} ms  "
            f"{r['select_ms_median']:>10.3f} ms  {r['median_vs_single']:>13.2f}  "
            f"{r['p99_vs_own_median']:>14.2f}  {r['decode_core_fraction']:>16.3f}"
        )
    print(f"figure: {path}")
    return 0


def _scaling_point(row: dict[str, float]) -> str:
    tested = f" (all tested {row['no_broad_phase_ms']:.2f})" if "no_broad_phase_ms" in row else ""
    return f"{row['size']}: {row['select_ms']:.2f} ms{tested}"


def _table(results: list[dict[str, Any]]) -> str:
    head = (
        f"{'scenario':<11}{'frames':>7}{'cycle med':>10}{'p90':>7}{'p99':>7}{'max':>7}{'paper':>7}"
        f"{'x paper':>8} | {'ekf':>5}{'relin':>6}{'pred':>6}{'select':>7}{'ctrl':>6}{'enc':>6} | "
        f"{'brute':>7}{'speedup':>8}{'>=':>6}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(
            f"{r['scenario']:<11}{r['frames']:>7}{r['cycle_ms_median']:>10.2f}{r['cycle_ms_p90']:>7.2f}"
            f"{r['cycle_ms_p99']:>7.2f}{r['cycle_ms_max']:>7.2f}{r['paper_ms']:>7.1f}"
            f"{r['speedup_vs_paper_cycle']:>7.1f}x | "
            f"{r['ekf_ms_median']:>5.2f}{r['relinearize_ms_median']:>6.2f}{r['predict_ms_median']:>6.2f}"
            f"{r['select_ms_median']:>7.2f}{r['control_ms_median']:>6.2f}{r['encode_ms_median']:>6.2f} | "
            f"{r['bruteforce_select_ms_median']:>7.2f}{r['speedup_vs_bruteforce']:>7.1f}x"
            f"{r['target_same_or_further']:>3}/{r['bruteforce_frames']:<3}"
        )
    units = ", ".join(
        f"{r['scenario']} {r['cycle_units_median']:.0f} / {r['cycle_units_p99']:.0f}" for r in results
    )
    lines.append(
        "ms; phases are medians; 'brute' the paper's discrete selector on the same inputs, "
        "'>=' camera frames where the continuous target is the same or further along"
    )
    lines.append(
        f"calibration unit {results[0]['unit_ms']:.4f} ms (one 13-state Kalman predict + update, timed "
        f"beside each cycle; median); cycle median / p99 in units, each cycle in its own: {units}"
    )
    return "\n".join(lines)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="time the control cycle per phase against the paper's Table I",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--json", action="store_true", help="one JSON object per scenario on stdout")
    add_estimate_wind_argument(p)
    add_slow_core_argument(p)
    p.add_argument(
        "--scenario",
        nargs="+",
        choices=SCENARIOS,
        default=list(SCENARIOS),
        metavar="NAME",
        help=f"scenarios to replay (default all: {', '.join(SCENARIOS)})",
    )
    p.add_argument(
        "--repeat",
        type=positive_int,
        default=REPEAT,
        metavar="N",
        help="replays of each flight (default %(default)s)",
    )
    p.add_argument(
        "--scaling",
        action="store_true",
        help="also time selection against obstacle count and path length, and plot it",
    )
    p.add_argument(
        "--scaling-repeat",
        type=positive_int,
        default=REPEAT,
        metavar="N",
        help="timed selections per scaling point (default %(default)s)",
    )
    p.add_argument(
        "--neighbours",
        type=positive_int,
        nargs="+",
        metavar="N",
        help="instead: the 3-Window cycle with N other vehicles' predictions each (and none), in one "
        "run, plotted (bench-neighbours.png)",
    )
    p.add_argument(
        "--figures",
        default=str(FIGURES_DIR),
        metavar="DIR",
        help="where the scaling plots go (default %(default)s)",
    )
    p.set_defaults(func=run_bench, extras=("sim",))
